"""The Ray backend: a local Ray instance with 2 CPUs plays the same episodes as the local process pool, and the
records are byte-identical (line for line; lines are appended in the order episodes finish, on either backend).

Ray is an optional extra (``pip install -e ".[ray]"``) and not part of ``.[dev]``: without it these tests skip,
except the one checking that asking for Ray without it is a clear error.
"""

from __future__ import annotations

import dataclasses

import pytest
from rich.console import Console

from swingrl import cli
from swingrl.eval import backends
from swingrl.eval.evaluate import EvalConfig, evaluate
from swingrl.eval.metrics import RECORDS_FILE, TRACES_FILE

needs_ray = pytest.mark.skipif(not backends.ray_available(), reason='Ray is not installed (pip install -e ".[ray]")')
CFG = EvalConfig(methods=("pid", "prior"), levels=("L0", "L1"), episodes=3, first_episode=1, workers=2, traces=True)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[ray]")')
    backends.init_ray(None, num_cpus=2)
    yield ray
    ray.shutdown()


def _lines(path) -> list[bytes]:
    return sorted(path.read_bytes().splitlines(keepends=True))


@needs_ray
def test_ray_records_are_byte_identical_to_the_local_pool(local_ray, tmp_path):
    local = evaluate(dataclasses.replace(CFG, out=tmp_path / "local"), console=Console(quiet=True))
    on_ray = evaluate(dataclasses.replace(CFG, out=tmp_path / "ray", backend="ray"), console=Console(quiet=True))
    assert on_ray == local
    assert len(_lines(tmp_path / "ray" / RECORDS_FILE)) == 12
    for name in (RECORDS_FILE, TRACES_FILE):
        assert _lines(tmp_path / "ray" / name) == _lines(tmp_path / "local" / name)
    assert (tmp_path / "ray" / "summary.json").read_bytes() == (tmp_path / "local" / "summary.json").read_bytes()


@needs_ray
def test_a_failing_episode_on_ray_is_named(local_ray, tmp_path):
    with pytest.raises(backends.EpisodeError, match="crash on L0, episode 1"):
        evaluate(dataclasses.replace(CFG, methods=("crash",), levels=("L0",), episodes=1, traces=False,
                                     out=tmp_path / "crash", backend="ray"),
                 factory=_crashing_factory, console=Console(quiet=True))


def _crashing_factory(method, level):
    if method != "crash":
        raise ValueError(f"unknown method {method!r}")
    return _Crash()


class _Crash:
    def reset(self, obs):
        self.steps = 0

    def act(self, obs):
        raise RuntimeError("scripted failure")


def test_ray_without_ray_is_one_clear_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(backends, "ray_available", lambda: False)
    assert cli.main(["eval", "--methods", "pid", "--levels", "L0", "--episodes", "1", "--backend", "ray",
                     "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"swingrl eval: error: {backends.RAY_INSTALL_HINT}"]
    with pytest.raises(ValueError, match="needs --backend ray"):
        backends.make_backend("local", address="auto")


@needs_ray
def test_a_sweep_on_ray_publishes_the_artifact_a_local_run_makes(local_ray, tmp_path):
    from swingrl.rl.sweep import SweepConfig, sweep
    from test_sweep import TINY

    local = sweep(SweepConfig(seeds=(5,), out=tmp_path / "local", train=TINY, publish=tmp_path / "local_seeds"))
    on_ray = sweep(SweepConfig(seeds=(5,), out=tmp_path / "ray", train=TINY, publish=tmp_path / "ray_seeds",
                               backend="ray"))
    for name in ("actor.pt", "critic.pt", "normalisation.json"):
        assert (on_ray[5] / name).read_bytes() == (local[5] / name).read_bytes()
