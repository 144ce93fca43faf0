"""The rig install against the full one: size on disk and the controller's start-up time, side by side.

    python benchmarks/install_size.py [--repeats 3] [--out docs/results/install_size.txt]
    python benchmarks/install_size.py --quick    # this environment only, no fresh ones (~20 s), writes nothing

Two fresh virtual environments in a temporary folder: ``pip install .[rig]`` (what a robot PC installs: the
base and the rig extra, no torch) and the README's install (its two pip commands: PyTorch's CPU build, then
``requirements/install.txt``: every extra), both at the pinned versions. For each: the size of the environment on disk, the time
to import what `swingrl rig serve` imports, and the start-up time of `swingrl rig serve` on the shipped swingrl
bundle (exported once, by this checkout's install): from the process start to its first command on the bus,
median of ``--repeats`` starts. pip takes the packages from its cache where it has them (the README's install
fetched them).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "install_size.txt"


def make_venv(path: Path, commands: list[list[str]], env: dict) -> tuple[Path, float]:
    """A fresh environment at ``path`` with ``pip install ARGS`` for each of ``commands``, in order, run from the
    repository root; and the seconds pip took."""
    subprocess.run([sys.executable, "-m", "venv", str(path)], check=True)
    python = path / "bin" / "python"
    began = time.monotonic()
    for args in commands:
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", *args],
                       check=True, env=env, cwd=ROOT)
    return python, time.monotonic() - began


def size_mb(path: Path) -> float:
    total = 0
    for folder, _, files in os.walk(path):
        for name in files:
            file = Path(folder) / name
            if not file.is_symlink():
                total += file.stat().st_size
    return total / 1e6


def import_seconds(python: Path, env: dict) -> float:
    code = ("import time; t = time.perf_counter(); import swingrl.rig.serve, swingrl.rig.bundle, "
            "swingrl.rig.runtime, onnxruntime, zenoh; print(time.perf_counter() - t)")
    return float(subprocess.run([str(python), "-c", code], capture_output=True, text=True, env=env, check=True,
                                cwd=ROOT.parent).stdout)


def start_seconds(python: Path, bundle: Path, env: dict) -> float:
    """Process start → the first command it publishes (received here over loopback Zenoh)."""
    from swingrl.rig.simrig import free_endpoint, rig_command
    from swingrl.rig.transport import Link

    endpoint, epoch = free_endpoint(), time.monotonic()
    got: list[float] = []
    with Link(listen=[endpoint], sends=(), receives=("command",),
              on_payload=lambda kind, payload, arrival: got.append(time.monotonic())):
        began = time.monotonic()
        server = subprocess.Popen(rig_command("serve", "--bundle", bundle, "--connect", endpoint, "--epoch",
                                              repr(epoch), "--ticks", 3, python=python),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
                                  cwd=ROOT.parent)
        _, errors = server.communicate(timeout=300)
        if server.returncode != 0 or not got:
            raise RuntimeError(f"swingrl rig serve failed ({server.returncode}): {errors[-2000:]}")
    return got[0] - began


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--quick", action="store_true", help="measure this environment only; write nothing")
    args = parser.parse_args()
    from swingrl.rig.simrig import bundle_of

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    pinned = str(ROOT / "requirements" / "pinned.txt")
    installs = {"rig: pip install .[rig]": [["-c", pinned, ".[rig]"]],
                "full: the README's install": [["--no-deps", "-r", "requirements/torch.txt"],
                                               ["-r", "requirements/install.txt"]]}
    if args.quick:
        installs, args.repeats = {"this environment": None}, 1
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bundle = bundle_of("swingrl", Path(tmp))
        for k, (name, requirements) in enumerate(installs.items()):
            venv = Path(tmp) / f"venv{k}" if requirements else Path(sys.prefix)
            python, pip_s = make_venv(venv, requirements, env) if requirements else (Path(sys.executable), 0.0)
            has_torch = subprocess.run([str(python), "-c", "import torch"], capture_output=True, env=env,
                                       cwd=ROOT.parent).returncode == 0
            imports = statistics.median(import_seconds(python, env) for _ in range(args.repeats))
            starts = statistics.median(start_seconds(python, bundle, env) for _ in range(args.repeats))
            rows.append((name, size_mb(venv), has_torch, pip_s, imports, starts))
            if requirements:
                shutil.rmtree(venv)
    lines = [f"`python benchmarks/install_size.py{''.join(' ' + a for a in sys.argv[1:])}`", "",
             f"| install | size on disk (MB) | torch | pip install (s) | rig serve imports (s) | rig serve start → "
             f"first command (s), median of {args.repeats} |", "|---|---|---|---|---|---|"]
    for name, size, has_torch, pip_s, imports, starts in rows:
        lines.append(f"| {name} | {size:.0f} | {'yes' if has_torch else 'no'} | {pip_s:.0f} | {imports:.2f} | "
                     f"{starts:.2f} |")
    if len(rows) == 2:
        lines += ["", f"rig / full: size {rows[0][1] / rows[1][1]:.2f}, start-up {rows[0][5] / rows[1][5]:.2f} "
                      "(the pip times depend on pip's cache and the network)"]
    text = "\n".join(lines)
    print(text)
    if not args.quick:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
