"""`swingrl rig camera-trials`: L5 with its cameras as pixels, across processes, beside the geometric channel.

Each trial is one L5 benchmark episode with plate cameras (``L5:cameras=N``) played by three processes
on loopback Zenoh: ``swingrl rig sim --cameras`` steps the physics and renders the cameras'
images (published after the level's delay, stamped with their capture time), ``swingrl rig perceive`` detects the
tags and publishes the ``camera`` packets, and ``swingrl rig serve`` runs the exported controller on them, whose
commands the simulated robot executes. Beside each, the same episode and controller in one process with the
geometric camera channel (``sim.camera_channel``: what the ladder's ``cameras=N`` levels evaluate).

Rendering three 640×480 images takes a few tenths of a second on a CPU, so the rig clock runs slower than real
time (``--time-scale`` 0.05 by default: a control period of 0.1 s is 2 wall seconds). Writes ``OUT/trials.jsonl``
(each wire trial's result with perception's summary), ``OUT/in_process.jsonl`` and ``OUT/REPORT.md``; an
interrupted run resumes.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from swingrl.episodes import BENCHMARK_SEED
from swingrl.levels import get_level
from swingrl.runfiles import append_line, locked, open_for_append

TRIALS_FILE = "trials.jsonl"
IN_PROCESS_FILE = "in_process.jsonl"


@dataclass(frozen=True)
class CameraTrialsConfig:
    out: Path = Path("results/camera_trials")
    """Results directory: trials.jsonl, in_process.jsonl, REPORT.md."""
    method: str = "swingrl"
    """Learned method, exported from its shipped checkpoint."""
    level: str = "L5:cameras=3"
    """The level: one with plate cameras (cameras=N)."""
    trials: int = 3
    """Trials: benchmark episodes first_episode … first_episode + trials − 1."""
    first_episode: int = 0
    """The first trial's episode."""
    time_scale: float = 0.05
    """Rig seconds per wall second (rendering is slow: keep it below 1)."""


def run_camera_trial(bundle: Path, level: str, episode: int, time_scale: float, workdir: Path,
                     kill_perception_at: float | None = None) -> dict:
    """One trial with all three processes (module docstring): the rig's judged result with perception's summary
    and the rig's per-step trace. ``kill_perception_at``: SIGKILL the perception process once the rig clock reads
    this (a fault trial: the camera pipeline dies; the result then holds ``killed_at``, and no summary)."""
    from swingrl.rig.calibration import calibration_yaml
    from swingrl.rig.config import RigClock
    from swingrl.rig.simrig import ServerProcess, free_endpoint, rig_command, run_sim
    from swingrl.sim.cameras import plate_cameras

    calibration = workdir / "calibration.yaml"
    calibration.write_text(calibration_yaml(plate_cameras(get_level(level).cameras)))
    controller, rig, epoch = free_endpoint(), free_endpoint(), time.monotonic()
    server = ServerProcess(bundle, controller, epoch, time_scale)
    stderr = tempfile.TemporaryFile(mode="w+")
    perceive = subprocess.Popen(rig_command("perceive", "--calibration", calibration, "--source", "sim",
                                            "--connect", controller, rig, "--epoch", repr(epoch), "--time-scale",
                                            time_scale), stdout=subprocess.PIPE, stderr=stderr, text=True)
    killed = {}
    if kill_perception_at is not None:
        clock = RigClock(epoch, time_scale)

        def kill():
            clock.sleep_until(kill_perception_at)
            perceive.kill()
            killed["at"] = clock.now()

        threading.Thread(target=kill, daemon=True).start()
    trace = workdir / "sim.json"
    try:
        result = run_sim(controller, epoch, time_scale, level, episode, stop=True, listen=rig, cameras=True,
                         timeout=3600.0, out=trace)
    except BaseException:
        server.kill()
        perceive.kill()
        raise
    finally:
        perceive.terminate()
    stdout, _ = perceive.communicate(timeout=60)
    summary = server.finish()
    stderr.seek(0)
    lines = stdout.strip().splitlines()
    return {**result, "perception": json.loads(lines[-1]) if not killed and lines else None,
            "perception_lines": stderr.read().strip().splitlines()[:20],
            "controller": summary["trials"][-1]["counters"], "trace": json.loads(trace.read_text())["trace"],
            **({"killed_at": killed["at"]} if killed else {})}


def run(cfg: CameraTrialsConfig, progress=print) -> Path:
    from swingrl.rig.bundle import export, load_bundle
    from swingrl.rig.simrig import play_in_process

    level = get_level(cfg.level)
    if not level.cameras:
        raise ValueError(f"--level must have plate cameras (cameras=N, e.g. L5:cameras=3), got {cfg.level}")
    if not 0 < cfg.time_scale <= 1:
        raise ValueError(f"--time-scale must lie in (0, 1], got {cfg.time_scale}")
    cfg.out.mkdir(parents=True, exist_ok=True)
    bundle = cfg.out / "bundles" / cfg.method
    if not bundle.exists():
        export(cfg.method, bundle)
    with locked(cfg.out, "swingrl rig camera-trials"), open_for_append(cfg.out / TRIALS_FILE) as wire_file, \
            open_for_append(cfg.out / IN_PROCESS_FILE) as local_file:
        wire, local = _read(cfg.out / TRIALS_FILE), _read(cfg.out / IN_PROCESS_FILE)
        for episode in range(cfg.first_episode, cfg.first_episode + cfg.trials):
            if episode not in local:
                result = play_in_process(load_bundle(bundle).make_agent(), level, episode, BENCHMARK_SEED)
                result.pop("executed")
                ages = result.pop("observation_age")
                local[episode] = {"episode": episode, "level": level.name, **result,
                                  "mean_observation_age": sum(ages) / len(ages)}
                append_line(local_file, local[episode])
            if episode not in wire:
                started = time.monotonic()
                with tempfile.TemporaryDirectory() as tmp:
                    result = run_camera_trial(bundle, level.name, episode, cfg.time_scale, Path(tmp))
                result.pop("trace")
                wire[episode] = {**result, "wall_seconds": round(time.monotonic() - started, 1)}
                append_line(wire_file, wire[episode])
            progress(f"episode {episode}: wire strict {wire[episode]['strict']} ({wire[episode]['failure']}), "
                     f"geometric in process strict {local[episode]['strict']} ({local[episode]['failure']})")
        report = cfg.out / "REPORT.md"
        report.write_text(render_report(cfg, wire, local))
    return report


def _read(path: Path) -> dict[int, dict]:
    with open(path, encoding="utf-8") as f:
        return {int(r["episode"]): r for r in map(json.loads, filter(str.strip, f))}


def render_report(cfg: CameraTrialsConfig, wire: dict, local: dict) -> str:
    lines = [f"# {cfg.level} through pixels: rendered cameras → rig perceive → rig serve → the simulated robot", "",
             f"`swingrl rig camera-trials --method {cfg.method} --level {cfg.level} --trials {cfg.trials} "
             f"--first-episode {cfg.first_episode} --time-scale {cfg.time_scale:g}`", "",
             "| episode | wire: outcome | wire: steps | late commands | frame sets | packets | lost (why) | "
             "perception p50 / p99 (ms) | geometric in process: outcome | steps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for episode in sorted(wire):
        w, p = wire[episode], local.get(episode)
        seen = w["perception"]
        outcome = "strict" if w["strict"] else w["failure"]
        lines.append(f"| {episode} | {outcome} | {w['steps']} | {w['commands']['late'] + w['commands']['missing']} | "
                     f"{seen['frame_sets']} | {seen['packets']} | {seen['lost'] or 'none'} | "
                     f"{seen['work_ms']['p50']:.1f} / {seen['work_ms']['p99']:.1f} | "
                     f"{('strict' if p['strict'] else p['failure']) if p else '–'} | {p['steps'] if p else '–'} |")
    same = sum(1 for e in wire if e in local and bool(wire[e]["strict"]) == bool(local[e]["strict"]))
    lines += ["", f"The wire and the geometric channel agree on the strict outcome of {same} of {len(wire)} trials. "
              "The wire's packets come from rendered pixels read by OpenCV, the geometric channel's from the fitted "
              "model of them (docs/cameras.md): their noise differs frame by frame, so the commands differ and a "
              "trial's outcome can."]
    return "\n".join(lines) + "\n"


def main(cfg: CameraTrialsConfig) -> int:
    report = run(cfg)
    print(report.read_text())
    return 0
