"""The rig extra alone: `pip install .[rig]` in a fresh virtual environment has no torch and serves a bundle.

A robot PC installs what the controller needs and nothing else (pyproject.toml: the base install plus ONNX
Runtime, Zenoh, MCAP and cryptography). The bundle is exported here (exporting traces the torch networks: the
train extra); the fresh install's `swingrl rig serve` then runs it against the simulated rig of this install
for a whole trial. pip takes the pinned versions (requirements/pinned.txt), which the README's install has
already fetched, so the packages come from pip's cache where it has them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swingrl.rig.simrig import ServerProcess, bundle_of, free_endpoint, run_sim

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_rig_extra_alone_has_no_torch_and_serves_a_bundle(tmp_path):
    venv = tmp_path / "rig-venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    install = subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                              "-c", str(ROOT / "requirements" / "pinned.txt"), f"{ROOT}[rig]"],
                             capture_output=True, text=True, env=env, cwd=tmp_path)
    assert install.returncode == 0, install.stderr[-3000:]
    probe = subprocess.run([str(python), "-c", "import importlib.util as u, swingrl; "
                            "print([m for m in ('torch', 'tensorboard', 'onnx', 'onnxruntime', 'zenoh') "
                            "if u.find_spec(m)], swingrl.__file__)"],
                           capture_output=True, text=True, env=env, cwd=tmp_path, check=True)
    assert probe.stdout.split("]")[0] == "['onnxruntime', 'zenoh'", probe.stdout  # no torch, no onnx
    assert str(venv) in probe.stdout  # the fresh install's package, not this checkout's
    training = subprocess.run([str(python), "-m", "swingrl.cli", "train", "--out", str(tmp_path / "run")],
                              capture_output=True, text=True, env=env, cwd=tmp_path)
    assert training.returncode == 2 and "pip install 'swingrl[train]'" in training.stderr, training.stderr[-2000:]

    bundle = bundle_of("swingrl", tmp_path)  # exported by this (full) install
    endpoint, epoch, scale = free_endpoint(), time.monotonic(), 5.0
    server = ServerProcess(bundle, endpoint, epoch, scale, out=tmp_path / "serve.json", python=python)
    try:
        result = run_sim(endpoint, epoch, scale, "L5", 0, stop=True)
        summary = server.finish(timeout=120)
    finally:
        server.kill()
    assert summary["method"] == "swingrl" and len(summary["trials"]) == 1
    assert summary["ticks"] > 20 and summary["malformed"] == 0
    assert result["steps"] > 20 and result["seated_60s"]  # the fresh install's controller seated the payload
