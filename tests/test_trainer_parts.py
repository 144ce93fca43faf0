"""The trainer's parts on their own: the run log, the curriculum's continued start, the config's own checks."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from swingrl.rl.curriculum import SCHEDULES, Curriculum, PromotionGate
from swingrl.rl.run_log import VALIDATION_FILE, RunLog
from swingrl.rl.train import TrainConfig, TrainingError


def _row(step: int) -> dict:
    return {"step": step, "success_strict": 0.5, "success_broad": None, "time_to_seat_median_s": 6.0}


def test_the_run_log_appends_rows_and_a_resume_drops_the_ones_it_will_repeat(tmp_path):
    log = RunLog(tmp_path)
    log.validation([_row(100), _row(200)])
    log.validation([_row(300)])
    log.scalars({"loss": 1.0, "rolling/return": 2.0}, 300)
    log.close()
    assert [json.loads(r)["step"] for r in (tmp_path / VALIDATION_FILE).read_text().splitlines()] == [100, 200, 300]
    with open(tmp_path / VALIDATION_FILE, "a") as f:  # a kill mid-line
        f.write('{"step": 4')
    resumed = RunLog(tmp_path, resume_step=200)  # the checkpoint was at step 200: 300 runs again
    assert resumed.logged_steps == {100, 200}
    resumed.validation([_row(300)])
    resumed.close()
    assert [json.loads(r)["step"] for r in (tmp_path / VALIDATION_FILE).read_text().splitlines()] == [100, 200, 300]
    assert any((tmp_path / "tensorboard").iterdir())


def test_a_continued_schedule_starts_at_its_stage_with_the_history_it_was_given():
    stages = SCHEDULES["descent"]
    history = [{"step": 10, "stage": "stage1", "position": 0.1, "success_rate": 0.9, "event": "advance"}]
    curriculum = Curriculum.continued(stages, PromotionGate(), 2, history)
    assert curriculum.stage == stages[2] and curriculum.position == 0.0 and curriculum.history == history
    assert curriculum.history is not history  # its own list: the run appends to it
    for finished in (0, 3):
        with pytest.raises(ValueError, match="finished stages"):
            Curriculum.continued(stages, PromotionGate(), finished, history)


@pytest.mark.parametrize("change,says", [
    ({"num_envs": 0}, "num_envs and num_steps must be >= 1"),
    ({"validation_level": "L9"}, "--validation-level"),
    ({"threads": 0}, "--threads"),
    ({"max_iterations": 0}, "--max-iterations"),
    ({"num_envs": 1, "pipeline": True}, "--pipeline steps two groups"),
    ({"workers": 17}, "--workers must be between 0 and --num-envs"),
    ({"workers": -1}, "--workers must be between 0 and --num-envs"),
    ({"workers": 2, "pipeline": True}, "--pipeline needs --workers 0"),
])
def test_a_config_checks_itself_before_anything_is_built(change, says):
    with pytest.raises(TrainingError, match=says):
        dataclasses.replace(TrainConfig(), **change).validate()
    TrainConfig().validate()  # the defaults train


# The weights of a tiny run (both stages, the ramp advancing every two episodes so the channel and the world model
# matter), straight and stopped after 3 PPO updates and resumed, with the pinned versions (requirements/pinned.txt).
# In turn: the bits the trainer gave before it was split into parts. Pipelined (--pipeline): other bits (the policy
# samples for each group of simulations in turn, and each group draws its own episodes), but the same ones whatever
# the threads' timing. In worker processes (--workers 2): other bits again (each worker samples from its own
# generator; a ramp advance reaches new episodes at the next rollout). The bits depend on the CPU's SIMD level too
# (torch picks its kernels by torch.backends.cpu.get_cpu_capability(), oneDNN its LSTM kernels by the AVX-512
# extensions), so the pins are per level (:func:`simd_level`); on any CPU a resumed run is the straight run, bit for
# bit. The AVX2 pins come from the machine where the shipped command gave the shipped files byte for byte; on a CPU
# whose level has no pins only the resume is checked.
AVX512_DEVELOPMENT = (  # the 2-core development machine (an AMD EPYC)
    "AVX512 avx512_bf16 avx512_bitalg avx512_vbmi2 avx512_vnni avx512_vp2intersect avx512_vpopcntdq avx512bw "
              "avx512cd avx512dq avx512f avx512ifma avx512vbmi avx512vl")


def simd_level() -> str:
    """torch's CPU capability, with the CPU's AVX-512 and AMX extensions where it has AVX-512 (Linux)."""
    level = torch.backends.cpu.get_cpu_capability()
    if level == "AVX512":
        cpuinfo = Path("/proc/cpuinfo")
        flags = next((line.split(":", 1)[1].split() for line in cpuinfo.read_text().splitlines()
                      if line.startswith("flags")), []) if cpuinfo.exists() else []
        level = " ".join([level, *sorted(f for f in set(flags) if f.startswith(("avx512", "amx")))])
    return level


TINY_RUN_SHA256 = {
    "AVX2": {
        ("swingrl", "in turn"): {"actor.pt": "466cf03d0cc8d3f818ad96a409e81366c3b051c0ac550d55a42d63cffca5a1f0",
                                 "critic.pt": "e8bfbd014adfa60bff808e2d29055754d35e21c75ebe3b5763eda48364a4bebb",
                                 "world_model.pt": "2fcf2674819c6bf131e901294547849e9570efb07f762f15768f55ab854a6d42"},
        ("residual-rl", "in turn"): {"actor.pt": "9ab8e7494c70c377fd4a480ffb27a7195c78b956ff3190c0ad7462359ac5e17d",
                                     "critic.pt": "248ede35fdd144b338394489375a5bf9ffa08ff4e03a09881f2ec08ff09a7696"},
        ("swingrl", "pipelined"): {"actor.pt": "a60a47db84fd76cfa5b708bff2a60eb06c74869d885de9da4dc2dd5defce5e4b",
                                   "critic.pt": "a96f897ac3de3bc61a6e13fa0728f1532f996eccbe736f3c7e88b3870e54d535",
                                   "world_model.pt": "7f21343783cbbb29621cd527ee8efb5e743457b74abbde71a95f47f6b1001e25"},
        ("residual-rl", "pipelined"): {"actor.pt": "90cdedbd0d930beb7fa227dcadc404d0c4051b4df2158b0d3a205cf0bbc83478",
                                       "critic.pt": "60a9c38154e9f0c1921929604e646970e436c2ed1ac9ec19d62a6525d7c84304"},
    },
    AVX512_DEVELOPMENT: {
        ("swingrl", "in turn"): {"actor.pt": "bd1af111bde6548e5eda99a59d88c0a193b1837d3e8ce6450007ffbc584c8e53",
                                 "critic.pt": "28d5c142120765d38a4b8bd72b3675a99f4d9e022caabd4a87d398bf680e7473",
                                 "world_model.pt": "f551138fbe5314393bcf18ecd92b8c404fb82fc95bee9222f45999271e175acf"},
        ("residual-rl", "in turn"): {"actor.pt": "037bf5c15f3a591c316e3c182d46a2f95692dd36925d51350e26f7461432281e",
                                     "critic.pt": "33fbfe479058319220c02a06419dcb26d09fa50d12cc31ef638b526e6574d8fe"},
        ("swingrl", "pipelined"): {"actor.pt": "7ededdb59fb924b8459cba0c5e1f7fa3efde75a30ccea6b143d0df0c2c75e8da",
                                   "critic.pt": "c7bbc87b3a3728c12843f741e21fc1be7632f2d782ee32b80fe0275ef8f0d7d7",
                                   "world_model.pt": "00d6ca4ce85dd49c31336a8b65ff9270662be0357e2e37f4be14272d899b1959"},
        ("residual-rl", "pipelined"): {"actor.pt": "35020bbde80a1e074fdb50dd69388c2414e5a313a163edf3c89b429213c8098b",
                                       "critic.pt": "d20056ac824a1a2e72d5d38e48e56bf79b4e3014eb1259345cd6da6e73692b4a"},
        ("swingrl", "workers"): {"actor.pt": "63cfbf393e1dee8c977adfafdb0c23d0288dbf793a1b7ffba2ce0ac32ac574b8",
                                 "critic.pt": "7c6182530486b77263ad37d5c18d1704b41694276f4b59e232ba2b04a4c9b1e1",
                                 "world_model.pt": "16df92cb36ae461742b30e95e9c31ae2a01621adb46e5bd9a26c935c221de90e"},
    },
}
MODES = {"in turn": {}, "pipelined": {"pipeline": True}, "workers": {"workers": 2}}
CASES = [("swingrl", "in turn"), ("residual-rl", "in turn"), ("swingrl", "pipelined"), ("residual-rl", "pipelined"),
         ("swingrl", "workers")]


@pytest.mark.slow
@pytest.mark.parametrize("method,mode", CASES, ids=lambda v: str(v))
def test_a_tiny_run_gives_the_pinned_weights_straight_and_resumed(method, mode, tmp_path):
    import hashlib

    from test_reproducibility import pinned_versions, version_differences

    from swingrl.rl.train import OnlineWorldModelConfig, train
    from swingrl.sim.core import EnvConfig

    diffs = version_differences(pinned_versions())
    if diffs:
        pytest.skip(f"installed versions differ from requirements/pinned.txt: {sorted(diffs)}")
    tiny = TrainConfig(method=method, out=tmp_path / "straight", num_envs=4, num_steps=24, stage_steps=(96, 384),
                       env=EnvConfig(episode_steps=40), threads=1, progress=False, validate_every=2,
                       validation_episodes=1, validate_in_background=False, **MODES[mode],
                       promotion=PromotionGate(window=2, threshold=0.0),
                       world_model=OnlineWorldModelConfig(batch_episodes=2, updates_per_iteration=1))
    straight = train(tiny)
    first = dataclasses.replace(tiny, out=tmp_path / "resumed", max_iterations=3)
    train(first)
    resumed = train(dataclasses.replace(first, resume=True, max_iterations=None))
    got = [{f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(policy.glob("*.pt"))}
           for policy in (straight, resumed)]
    assert got[0] == got[1], "a resumed run differs from the straight one"
    pins = TINY_RUN_SHA256.get(simd_level(), {})
    if (method, mode) not in pins:
        pytest.skip(f"no pinned weights for {method}, {mode} on a CPU of SIMD level {simd_level()!r} (the resumed run "
                    "matched the straight one)")
    assert got[0] == pins[(method, mode)]
