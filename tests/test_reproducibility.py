"""Committed results reproduce: with the pinned versions, rerunning committed records gives them byte for byte.

Chaotic swing amplifies a last-bit change in any library that computes an episode (mujoco 4.0.0 and 4.0.1 differ
in records of L2–L4), so the claim is exactly this: the pinned versions of ``requirements/pinned.txt`` give the
committed records. Where the installed versions differ from the pins, the rerun test is skipped with the
difference as its reason. The records are taken from L0–L2 (short episodes; the L3/L4 channel is still changing).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet

from swingrl import versions
from swingrl.agents.methods import make_agent
from swingrl.eval.evaluate import run_episode
from swingrl.sim.env import HoistEnv

ROOT = Path(__file__).resolve().parents[1]
PINS = ROOT / "requirements" / "pinned.txt"
RESULTS = ROOT / "docs" / "results" / "table2"
# (method, level) pairs rerun: each method and each of L0–L2 twice; per pair the committed record with the fewest
# steps (ties: lowest episode), so the whole test plays six short episodes
RERUN = (("pid", "L0"), ("mpc", "L0"), ("prior", "L1"), ("mpc", "L1"), ("pid", "L2"), ("prior", "L2"))
COMPARED_AT_LEAST = {"success_strict", "success_broad", "failure", "steps", "swing_angle_sum", "swing_energy_sum"}


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pinned_versions(path: Path = PINS) -> dict[str, str]:
    """{distribution: version} of the ``name==version`` lines of a constraints file (comments ignored)."""
    pins = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        (spec,) = req.specifier  # one exact pin per line
        if spec.operator != "==":
            raise ValueError(f"{path.name}: {line!r} is not an exact pin (name==version)")
        pins[_canonical(req.name)] = spec.version
    return pins


def _installed(name: str) -> str | None:
    env = versions.environment()
    return env[name] if name in env else versions.package_version(name)


def version_differences(pins: dict[str, str]) -> dict[str, tuple[str, str | None]]:
    """{distribution: (pinned, installed)} where the installed version does not satisfy its pin.

    A pin without a local label accepts any local build of that version (PEP 440): ``torch==2.13.0`` is met by
    the CPU wheel ``2.13.0+cpu``."""
    diffs = {}
    for name, pinned in pins.items():
        installed = _installed(name)
        if installed is None or not SpecifierSet(f"=={pinned}").contains(installed, prereleases=True):
            diffs[name] = (pinned, installed)
    return diffs


def _recorded_versions(obj) -> dict | None:
    """The versions dict a results file records (the first dict with a "mujoco" entry), if it records one."""
    if isinstance(obj, dict):
        if isinstance(obj.get("mujoco"), str):
            return obj
        obj = list(obj.values())
    if isinstance(obj, list):
        for item in obj:
            found = _recorded_versions(item)
            if found is not None:
                return found
    return None


def _committed_records() -> list[dict]:
    with open(RESULTS / "episodes.jsonl", encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def _shortest(records: list[dict], method: str, level: str) -> dict | None:
    mine = [r for r in records if r["method"] == method and r["level"] == level]
    return min(mine, key=lambda r: (r["steps"], r["episode"]), default=None)


# ------------------------------------------------------------------------------------------------- the pins
def test_pins_cover_the_numeric_packages_and_meet_pyproject_ranges():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    pins = pinned_versions()
    assert {_canonical(p) for p in versions.NUMERIC_PACKAGES} <= set(pins)
    with open(ROOT / "pyproject.toml", "rb") as f:
        dependencies = [Requirement(d) for d in tomllib.load(f)["project"]["dependencies"]]
    ranges = {_canonical(r.name): r.specifier for r in dependencies}
    for name, version in pins.items():
        if name in ranges:
            assert ranges[name].contains(version, prereleases=True), f"pin {name}=={version} outside {ranges[name]}"


def test_pin_parsing_and_local_builds(tmp_path):
    pins_file = tmp_path / "pins.txt"
    pins_file.write_text("# comment\nTorch==2.13.0  # the CPU build\n\nmujoco_core==4.0.1\n")
    assert pinned_versions(pins_file) == {"torch": "2.13.0", "mujoco-core": "4.0.1"}
    assert SpecifierSet("==2.13.0").contains("2.13.0+cpu") and not SpecifierSet("==4.0.1").contains("4.0.0")
    summary = {"rows": [{"method": "pid"}], "versions": {"mujoco": "4.0.1", "cpu": "x"}}
    assert _recorded_versions(summary) == summary["versions"] and _recorded_versions([{"method": "pid"}]) is None
    pins_file.write_text("numpy>=2\n")
    with pytest.raises(ValueError, match="not an exact pin"):
        pinned_versions(pins_file)


def test_committed_results_were_made_with_the_pins():
    """Where the committed summary records its versions, they are the pinned ones (else regenerate them)."""
    with open(RESULTS / "summary.json", encoding="utf-8") as f:
        recorded = _recorded_versions(json.load(f))
    if recorded is None:
        pytest.skip(f"{RESULTS.relative_to(ROOT)}/summary.json does not record the versions it was made with")
    pins = pinned_versions()
    stale = {k: (recorded[k], pins[_canonical(k)]) for k in recorded
             if _canonical(k) in pins and not SpecifierSet(f"=={pins[_canonical(k)]}").contains(recorded[k])}
    assert not stale, f"committed results were made with other versions than the pins {{name: (made, pinned)}}: {stale}"


# ------------------------------------------------------------------------------------- rerun committed records
@pytest.fixture(scope="module")
def pinned_install():
    diffs = version_differences(pinned_versions())
    if diffs:
        text = ", ".join(f"{k} {inst} (pinned {pin})" for k, (pin, inst) in sorted(diffs.items()))
        pytest.skip(f"installed versions differ from requirements/pinned.txt: {text}; committed records reproduce "
                    "only with the pins (the README's install)")
    return _committed_records()


@pytest.mark.parametrize("method,level", RERUN, ids=[f"{m}-{lv}" for m, lv in RERUN])
def test_committed_record_reruns_byte_for_byte(pinned_install, method, level):
    if method in CPU_DEPENDENT and _recorded_cpu() != versions.cpu_model():
        pytest.skip(f"{method} solves with OSQP and BLAS, whose kernels vary with the CPU: records made on "
                    f"{_recorded_cpu()} are compared only there, not on {versions.cpu_model()}")
    committed = _shortest(pinned_install, method, level)
    if committed is None:
        pytest.skip(f"no committed record of {method} on {level} in {RESULTS.relative_to(ROOT)}")
    record, _ = run_episode(HoistEnv(level), make_agent(method, level), method, committed["episode"],
                            committed["seed"])
    rerun = record.to_json()
    shared = set(rerun) & set(committed)
    assert COMPARED_AT_LEAST <= shared, f"committed records lack {COMPARED_AT_LEAST - shared}"
    differing = {k: (committed[k], rerun[k]) for k in sorted(shared)
                 if json.dumps(committed[k]) != json.dumps(rerun[k])}
    assert not differing, (
        f"{method} on {level}, episode {committed['episode']} (seed {committed['seed']}) does not reproduce "
        f"{{field: (committed, rerun)}}: {differing}. The installed versions are the pinned ones, so either the "
        f"committed records were not made with the pins (regenerate them: scripts/reproduce.sh), or the code "
        f"changed this episode, or this CPU ({versions.cpu_model()}) computes it differently from the one that "
        f"made them ({_recorded_cpu()})")


CPU_DEPENDENT = {"mpc"}  # the env, PID and the prior use scalar C math only (tests/test_env.py, SIMD test)


def _recorded_cpu() -> str:
    with open(RESULTS / "summary.json", encoding="utf-8") as f:
        recorded = _recorded_versions(json.load(f)) or {}
    return str(recorded.get("cpu", "not recorded"))


# The camera channel's records (docs/results/cameras): PnP in OpenCV, whose kernels may vary with the CPU, so they
# are compared where they were made
CAMERA_RESULTS = ROOT / "docs" / "results" / "cameras"
CAMERA_RERUN = (("prior", "L4:cameras=3"), ("prior-wm", "L5:cameras=1"))


@pytest.mark.parametrize("method,level", CAMERA_RERUN, ids=[f"{m}-{lv}" for m, lv in CAMERA_RERUN])
def test_committed_camera_record_reruns_byte_for_byte(pinned_install, method, level):
    with open(CAMERA_RESULTS / "summary.json", encoding="utf-8") as f:
        made_on = str((_recorded_versions(json.load(f)) or {}).get("cpu", "not recorded"))
    if made_on != versions.cpu_model():
        pytest.skip(f"the camera records were made on {made_on}, not on {versions.cpu_model()}")
    with open(CAMERA_RESULTS / "episodes.jsonl", encoding="utf-8") as f:
        committed = _shortest([json.loads(line) for line in f if line.strip()], method, level)
    assert committed is not None, f"no committed record of {method} on {level}"
    record, _ = run_episode(HoistEnv(level), make_agent(method, level), method, committed["episode"],
                            committed["seed"])
    rerun = record.to_json()
    differing = {k: (committed[k], rerun[k]) for k in sorted(set(rerun) & set(committed))
                 if json.dumps(committed[k]) != json.dumps(rerun[k])}
    assert not differing, f"{method} on {level}, episode {committed['episode']}: {differing}"
