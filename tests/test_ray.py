"""The Ray backend: a local Ray instance with 2 CPUs plays the same episodes as the local process pool, and the
records are byte-identical (line for line; lines are appended in the order episodes finish, on either backend).

Ray is an optional extra (``pip install -e ".[ray]"``) and not part of ``.[dev]``: without it these tests skip,
except the one checking that asking for Ray without it is a clear error.
"""

from __future__ import annotations

import dataclasses
import re
import socket
import time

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



def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_ray
def test_an_address_nobody_answers_is_one_line_within_the_deadline(tmp_path, capsys, monkeypatch):
    """A refused port, and a head that accepts the connection but never speaks Ray (a bare listening socket,
    like the proxies that made ray.init hang for good): each fails by the deadline, before any episode runs."""
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        for address in (f"127.0.0.1:{_closed_port()}", f"127.0.0.1:{silent.getsockname()[1]}"):
            start = time.monotonic()
            with pytest.raises(ValueError, match=f"(no Ray cluster answered|cannot join a Ray cluster) at "
                                                 f"--address {re.escape(address)}"):
                backends.check_ray_address(address, timeout_s=8.0)
            assert time.monotonic() - start < 12.0, address
        monkeypatch.setattr(backends, "RAY_CONNECT_TIMEOUT_S", 8.0)
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        assert cli.main(["eval", "--methods", "pid", "--levels", "L0", "--episodes", "1", "--backend", "ray",
                         "--address", address, "--out", str(tmp_path / "eval")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swingrl eval: error: ") and address in err[0]
    assert not (tmp_path / "eval" / RECORDS_FILE).exists()
