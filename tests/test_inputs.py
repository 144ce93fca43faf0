"""Bad input to the envs and to `swingrl render`: a one-line ValueError (exit code 2 from the CLI), never an
OverflowError, a silently truncated index or a traceback; the single and the vector env refuse the same keys."""

import numpy as np
import pytest

from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv

BAD_EPISODES = [2**63, 2**64 + 3, -1, 1.7, 2.0, "1", True, np.float64(3.0), None]
BAD_SEEDS = [2**63, 2**32, -1, 0.5, "0", True]


def _single(episode=0, seed=0):
    return HoistEnv("L0").reset(seed=seed, options={"episode": episode})


def _vector(episode=0, seed=0):
    return HoistVectorEnv("L0", num_envs=2).reset(seed=seed, options={"episodes": [3, episode]})


@pytest.mark.parametrize("reset", [_single, _vector], ids=["single", "vector"])
@pytest.mark.parametrize("episode", BAD_EPISODES, ids=repr)
def test_both_envs_refuse_an_episode_index_that_is_not_a_whole_int64_index(reset, episode):
    with pytest.raises(ValueError, match="whole episode index") as err:
        reset(episode=episode)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("reset", [_single, _vector], ids=["single", "vector"])
@pytest.mark.parametrize("seed", BAD_SEEDS, ids=repr)
def test_both_envs_refuse_a_seed_that_is_not_a_32_bit_benchmark_seed(reset, seed):
    """Seeds key the episode generators with 32 bits (scenario._streams): 2³² would replay seed 0's episodes."""
    with pytest.raises(ValueError, match="whole benchmark seed"):
        reset(seed=seed)


def test_the_largest_keys_play_and_a_refused_reset_changes_nothing():
    single = HoistEnv("L0")
    _, info = single.reset(seed=2**32 - 1, options={"episode": 2**63 - 1})
    assert (info["seed"], info["episode_index"]) == (2**32 - 1, 2**63 - 1)
    vector = HoistVectorEnv("L0", num_envs=2)
    _, infos = vector.reset(seed=2**32 - 1, options={"episodes": np.array([2**63 - 1, 4], dtype=np.uint64)})
    assert infos["episode_index"].tolist() == [2**63 - 1, 4] and infos["seed"].tolist() == [2**32 - 1] * 2
    for env, options in ((single, {"episode": 1.5}), (vector, {"episodes": [1, 1.5]})):
        with pytest.raises(ValueError):
            env.reset(seed=7, options=options)
        assert env.benchmark_seed == 2**32 - 1  # the refused seed was not taken


def test_the_vector_env_wants_one_index_per_simulation():
    env = HoistVectorEnv("L0", num_envs=2)
    for episodes in ([1, 2, 3], 5, [[1, 2]]):
        with pytest.raises(ValueError, match="must list 2 episode indices"):
            env.reset(options={"episodes": episodes})


@pytest.mark.parametrize("action", [np.array([0.01 + 0.5j, 0.0, 0.0]), np.zeros(3, complex), [True, False, False],
                                    np.ones(3, bool), np.array(["0.1", "0", "0"])], ids=repr)
def test_both_envs_refuse_bool_complex_and_string_actions(action):
    single = HoistEnv("L0")
    single.reset(seed=0, options={"episode": 0})
    with pytest.raises(ValueError, match="real numeric") as err:
        single.step(action)
    assert "\n" not in str(err.value)
    vector = HoistVectorEnv("L0", num_envs=2)
    vector.reset(seed=0, options={"episodes": [0, 1]})
    with pytest.raises(ValueError, match="real numeric"):
        vector.step(np.stack([np.asarray(action)] * 2))
    single.step(np.array([0.01, 0, 0], dtype=np.float32))  # real dtypes of any width still play
    vector.step(np.zeros((2, 3), dtype=np.int64))


@pytest.mark.parametrize("flag, value", [("--width", "0"), ("--width", "-320"), ("--height", "0"),
                                         ("--height", "-1")])
def test_render_refuses_a_non_positive_size_in_one_line(tmp_path, capsys, flag, value):
    from swingrl.cli import main

    out = tmp_path / "x.mp4"
    assert main(["render", flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("swingrl render: error: --width and --height must be positive") and "\n" not in err
    assert not out.exists()


def test_render_refuses_an_unknown_gl_backend_in_one_line(tmp_path, capsys, monkeypatch):
    from swingrl.cli import main

    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    out = tmp_path / "x.mp4"
    assert main(["render", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("swingrl render: error: MUJOCO_GL='nonsense' is not a MuJoCo OpenGL backend")
    assert "\n" not in err
    assert not out.exists()
