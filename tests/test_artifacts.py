"""swingrl.artifacts: one directory format, checked by SHA-256, loaded without unpickling code."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from swingrl import artifacts
from swingrl.agents.methods import SHIPPED_CHECKPOINTS


def small_weights() -> dict[str, dict]:
    torch.manual_seed(0)
    return {"actor": torch.nn.Linear(3, 2).state_dict(), "critic": torch.nn.Linear(4, 1).state_dict()}


def test_round_trip_keeps_weights_config_normalisation_and_provenance(tmp_path):
    weights = small_weights()
    artifacts.save(tmp_path / "a", "policy", weights, {"hidden": 8}, {"seed": 3}, {"scale": [1.0, 2.0]})
    art = artifacts.load(tmp_path / "a", "policy")  # NumPy arrays, read without torch
    tensors = artifacts.load(tmp_path / "a", "policy", tensors="torch").weights
    assert set(art.weights) == {"actor", "critic"}
    for name, sd in weights.items():
        assert all(np.array_equal(sd[k].numpy(), art.weights[name][k]) for k in sd)
        assert all(sd[k].numpy().dtype == art.weights[name][k].dtype for k in sd)
        assert all(torch.equal(sd[k], tensors[name][k]) for k in sd)
    assert art.config == {"hidden": 8} and art.normalisation == {"scale": [1.0, 2.0]}
    assert art.metadata["seed"] == 3
    for key in ("command", "git_commit", "versions", "created"):
        assert key in art.metadata
    assert art.metadata["versions"]["torch"] == torch.__version__
    artifacts.save(tmp_path / "b", "policy", weights, {}, {})
    assert artifacts.load(tmp_path / "b", "policy").normalisation is None


def test_damaged_swapped_foreign_or_unsafe_files_are_refused(tmp_path):
    path = artifacts.save(tmp_path / "a", "policy", small_weights(), {}, {})
    with pytest.raises(ValueError, match="not a 'world-model' one"):
        artifacts.load(path, "world-model")
    good = (path / "actor.pt").read_bytes()
    (path / "actor.pt").write_bytes(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(ValueError, match="damaged or was replaced"):
        artifacts.load(path, "policy")

    class Exploit:  # a pickle that would run code when unpickled
        def __reduce__(self):
            return (print, ("code ran",))

    torch.save({"weight": Exploit()}, path / "actor.pt")
    index = json.loads((path / "artifact.json").read_text())
    index["weights"]["actor"]["sha256"] = artifacts.sha256(path / "actor.pt")  # even with a matching checksum
    (path / "artifact.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match="not a readable torch state dict"):
        artifacts.load(path, "policy")
    with pytest.raises(ValueError, match="not a readable torch state dict"):
        artifacts.load(path, "policy", tensors="torch")
    (path / "artifact.json").unlink()
    with pytest.raises(FileNotFoundError):
        artifacts.load(path, "policy")
    with pytest.raises(ValueError, match="names a file"):
        artifacts.save(tmp_path / "c", "policy", {"../x": {}}, {}, {})


def test_the_torch_free_reader_gives_torch_load_s_values_for_every_dtype_and_layout(tmp_path):
    """swingrl.state_dicts reads what torch.save wrote: every dtype a state dict holds, 0-d tensors, views at an
    offset into a shared storage and transposed (non-contiguous) ones, nested containers and plain values."""
    from swingrl import state_dicts

    base = torch.arange(24, dtype=torch.float64).reshape(4, 6)
    obj = {"f32": torch.randn(3, 5, generator=torch.Generator().manual_seed(0)), "f64": base,
           "f16": torch.tensor([1.5, -2.25], dtype=torch.float16), "i64": torch.tensor([[1, -2], [3, 2**40]]),
           "i32": torch.tensor([7], dtype=torch.int32), "u8": torch.tensor([0, 255], dtype=torch.uint8),
           "bool": torch.tensor([True, False]), "scalar": torch.tensor(3.0), "view": base[1:3, 2:],
           "transposed": base.t(), "empty": torch.zeros(0, 4),
           "nested": {"steps": [torch.tensor(5), 2, 0.5, None, "x", (1, 2)]}}
    torch.save(obj, tmp_path / "w.pt")
    read = state_dicts.read(tmp_path / "w.pt")
    loaded = torch.load(tmp_path / "w.pt", weights_only=True)
    for key in ("f32", "f64", "f16", "i64", "i32", "u8", "bool", "scalar", "view", "transposed", "empty"):
        assert read[key].dtype == loaded[key].numpy().dtype and np.array_equal(read[key], loaded[key].numpy()), key
    assert read["nested"]["steps"][0] == 5 and read["nested"]["steps"][1:] == [2, 0.5, None, "x", (1, 2)]
    for bad in (b"not a zip", (tmp_path / "w.pt").read_bytes()[:200]):
        (tmp_path / "bad.pt").write_bytes(bad)
        with pytest.raises(state_dicts.StateDictError, match="not a readable torch state dict"):
            state_dicts.read(tmp_path / "bad.pt")
    torch.save({"w": torch.zeros(2, dtype=torch.bfloat16)}, tmp_path / "bf16.pt")  # NumPy has no bfloat16
    with pytest.raises(state_dicts.StateDictError, match="BFloat16Storage"):
        state_dicts.read(tmp_path / "bf16.pt")


def test_the_shipped_world_model_is_an_artifact():
    art = artifacts.load(SHIPPED_CHECKPOINTS / "wm_l4", "world-model")
    assert set(art.weights) == {"model"} and art.config["model"]["control_dt"] == 0.1
    assert art.metadata["git_commit"] and art.metadata["command"].startswith("swingrl train-wm")
    assert art.normalisation is not None


def _shipped_policies():
    return sorted(p.parent for p in SHIPPED_CHECKPOINTS.rglob("artifact.json")
                  if json.loads(p.read_text())["kind"] == "swingrl-policy")


@pytest.mark.parametrize("folder", _shipped_policies(), ids=lambda p: str(p.relative_to(SHIPPED_CHECKPOINTS)))
def test_every_shipped_policy_is_a_finished_run_of_the_training_command_at_a_clean_commit(folder):
    import re

    from swingrl.agents.methods import METHODS, reported_as
    from swingrl.agents.residual import load_policy
    from swingrl.rl.curriculum import SCHEDULES

    _, _, art = load_policy(folder)
    meta, training = art.metadata, art.config["training"]
    assert meta["command"].startswith(("swingrl train ", "swingrl sweep "))
    assert re.fullmatch(r"[0-9a-f]{40}", meta["git_commit"]), "trained at a dirty or unknown commit"
    schedule = ("descent" if training["method"] == "swingrl-descent"
                else "curriculum" if training["curriculum"] else "no-curriculum")
    stages = SCHEDULES[schedule]
    assert meta["finished"] and meta["steps"] >= sum(s.steps for s in stages)
    assert meta["final_stage"] == stages[-1].name
    assert meta["seed"] == training["seed"] and (folder / "validation.jsonl").is_file()
    assert {"versions", "wall_time_s", "gate_history"} <= set(meta)
    # The folder a method loads by default (or a seeds/<method>_s<seed> folder) holds what that method's name says.
    named = [m.name for m in METHODS.values() if m.default_checkpoint == folder]
    if folder.parent.name == "seeds":
        method, seed = re.fullmatch(r"(swingrl|residual_rl)_s(\d+)", folder.name).groups()
        named = [method.replace("_", "-")]
        assert int(seed) == meta["seed"]
    assert named and set(named) <= set(reported_as(training))


def test_the_command_is_named_as_a_user_types_it():
    from swingrl import cli

    assert artifacts.program_name(cli.__file__) == "swingrl"
    assert artifacts.program_name("/somewhere/else/cli.py") == "cli.py"
    assert artifacts.program_name("train_speed.py") == "train_speed.py"


def test_the_retrained_swingrl_run_reproduced_the_shipped_weights_byte_for_byte():
    """docs/results/retrain_swingrl_s0 is the artifact description of a second run of the shipped SwingRL policy's
    command at a later commit (the speed work): its weight files' hashes are the shipped files' hashes."""
    import re

    rerun = SHIPPED_CHECKPOINTS.parent / "docs" / "results" / "retrain_swingrl_s0"
    shipped = json.loads((SHIPPED_CHECKPOINTS / "swingrl" / "artifact.json").read_text())
    again = json.loads((rerun / "artifact.json").read_text())
    assert again["weights"] == shipped["weights"]
    meta = json.loads((rerun / "metadata.json").read_text())
    first = json.loads((SHIPPED_CHECKPOINTS / "swingrl" / "metadata.json").read_text())
    assert meta["command"] == first["command"] and meta["seed"] == first["seed"] == 0
    assert re.fullmatch(r"[0-9a-f]{40}", meta["git_commit"]) and meta["git_commit"] != first["git_commit"]
    assert meta["finished"] and meta["steps"] == first["steps"] and meta["gate_history"] == first["gate_history"]
