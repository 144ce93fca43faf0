"""`swingrl rig replay LOG.mcap [--plot OUT.png]`: rerun the controller on a log's inputs and compare its commands.

A :class:`~swingrl.rig.runtime.RigController` with the log's supervisor and runtime configs and a fresh agent (the
bundle or method the log names, or the one given) is started at each logged trial start, fed every tick's logged
inputs in their arrival order and ticked at the logged tick times. A deterministic controller reproduces every
logged command; a tick whose command (velocity or mode) differs is reported, with a one-line summary first.
``--plot`` draws one trial: payload offset, swing offset and command against time.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from swingrl import spaces
from swingrl.options import MaybeInt, MaybePath, MaybeStr
from swingrl.rig import messages
from swingrl.rig.log import LoggedRun, read_log
from swingrl.rig.runtime import RigController


@dataclass(frozen=True)
class ReplayConfig:
    log: Annotated[Path, tyro.conf.Positional]  # the MCAP log (swingrl.rig.log.TickLog)
    bundle: MaybePath = None  # the controller bundle to rerun (default: the one the log names)
    method: MaybeStr = None  # … or an in-process method (swingrl.agents.methods) with --level/--checkpoint
    level: MaybeStr = None  # the method's level (default: the one the log names)
    checkpoint: MaybePath = None  # the method's artifact (default: its shipped one)
    plot: MaybePath = None  # draw one trial to this PNG
    trial: MaybeInt = None  # which trial to plot (default: the last logged one in which the controller ran)

    @property
    def out(self) -> Path | None:
        """What the command writes (the CLI checks it before any work): the plot, if asked for."""
        return self.plot


@dataclass(frozen=True)
class Difference:
    trial: int
    tick: int
    time: float
    logged: tuple[tuple[float, ...], str]  # (velocity, mode)
    replayed: tuple[tuple[float, ...], str]

    def __str__(self) -> str:
        def show(command):
            velocity, mode = command
            return f"({', '.join(f'{v:+.6f}' for v in velocity)}) m/s {mode}"

        return (f"trial {self.trial} tick {self.tick} (t = {self.time:.3f} s): logged {show(self.logged)}, "
                f"replayed {show(self.replayed)}")


def replay(run: LoggedRun, make_agent: Callable) -> list[Difference]:
    """Rerun the controller on the logged inputs; every tick whose command differs from the logged one."""
    controller = RigController(make_agent, run.supervisor, run.runtime, clock_scale=run.clock_scale)
    trial, differences = None, []
    for record in run.ticks:
        if record["start"] is None:  # an idle tick, between trials
            if not controller.idle:
                controller.end()
        elif record["trial"] != trial:
            trial = record["trial"]
            controller.start(record["start"])
        for item in record["inputs"]:
            controller.on_message(_message(item), item["arrival"])
        command = controller.tick(record["time"])
        logged = (tuple(record["command"]), record["mode"])
        if (command.velocity, command.mode) != logged:
            differences.append(Difference(trial, record["tick"], record["time"], logged,
                                          (command.velocity, command.mode)))
    return differences


def _message(item: dict):
    """The logged input as its message, checked by the wire decoder."""
    return messages.decode(json.dumps({"kind": item["kind"], "version": messages.SCHEMA_VERSION, **item["message"]}))


def agent_factory(cfg: ReplayConfig, run: LoggedRun) -> Callable:
    """``make_agent`` of the controller to rerun: the config's bundle or method, else the one the log names."""
    named = run.agent
    bundle = cfg.bundle if cfg.bundle is not None else (None if cfg.method else named.get("bundle"))
    if bundle is not None:
        from swingrl.rig.bundle import load_bundle

        return load_bundle(bundle).make_agent
    method = cfg.method or named.get("method")
    if method is None:
        raise ValueError(f"{cfg.log} names no controller; pass --bundle DIR or --method NAME")
    from swingrl.agents.methods import make_agent

    logged = {} if cfg.method else named  # a method given here takes nothing from the log
    level = cfg.level or logged.get("level", "L0")
    checkpoint = cfg.checkpoint or logged.get("checkpoint")
    return lambda: make_agent(method, level, checkpoint)


def plot_trial(run: LoggedRun, out: Path, trial: int | None = None) -> None:
    """Payload offset (measured and estimated), swing offset r and the command against time, for one trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    in_trials = [r for r in run.ticks if r["start"] is not None]  # idle ticks between trials aside
    trials = sorted({r["trial"] for r in in_trials})
    if not trials:
        raise ValueError("the log holds no trial ticks to plot")
    if trial is None:  # the last trial in which the controller ran
        ran = [t for t in trials if any(r["trial"] == t and r["mode"] == "run" for r in run.ticks)]
        trial = (ran or trials)[-1]
    if trial not in trials:
        raise ValueError(f"the log holds trials {', '.join(map(str, trials))}, not {trial}")
    ticks = [r for r in in_trials if r["trial"] == trial]
    start = ticks[0]["start"]
    stepped = [r for r in ticks if r["state_estimate"] is not None]
    packets = [item["message"] for r in ticks for item in r["inputs"] if item["kind"] == "camera"
               and item["outcome"] == "used"]
    fig, (ax_p, ax_r, ax_c) = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for axis, name in enumerate("xy"):
        t = [r["time"] - start for r in stepped]
        color = f"C{axis}"
        ax_p.plot(t, [1e3 * r["state_estimate"][spaces.PAYLOAD_OFFSET.start + axis] for r in stepped],
                  color=color, label=f"{name} estimate")
        ax_p.plot([p["capture_stamp"] - start for p in packets], [1e3 * p["payload_offset"][axis] for p in packets],
                  ".", color=color, markersize=3, label=f"{name} camera")
        ax_r.plot(t, [1e3 * r["state_estimate"][spaces.SWING_OFFSET.start + axis] for r in stepped],
                  color=color, label=f"r_{name}")
    t = [r["time"] - start for r in ticks]
    for axis, name in enumerate("xyz"):
        ax_c.step(t, [1e3 * r["command"][axis] for r in ticks], where="post", label=f"v_{name}")
    for r in ticks:
        if r["mode"] != "run":
            ax_c.axvspan(r["time"] - start, r["time"] - start + run.runtime.control_dt, color="0.85", lw=0)
    ax_p.set_ylabel("payload offset (mm)")
    ax_r.set_ylabel("swing offset r (mm)")
    ax_c.set_ylabel("command (mm/s)")
    ax_c.set_xlabel("time since the trial start (s); grey: not in mode run")
    for ax in (ax_p, ax_r, ax_c):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    fig.suptitle(f"trial {trial}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _check_plot_path(out: Path) -> None:
    """A --plot path that cannot be written is one line before any replay."""
    if out.is_dir():
        raise ValueError(f"--plot {out} is an existing directory, not a file")
    above = next((p for p in out.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise ValueError(f"--plot {out} lies under {above}, which is a file")


def main(cfg: ReplayConfig) -> int:
    """0 when every command is reproduced, 1 when some tick differs (listed)."""
    if cfg.plot is not None:
        _check_plot_path(Path(cfg.plot))
    run = read_log(cfg.log)
    differences = replay(run, agent_factory(cfg, run))
    if differences:
        print(f"{cfg.log}: {len(differences)} of {len(run.ticks)} ticks differ from the logged commands")
        for difference in differences:
            print(f"  {difference}")
    else:
        print(f"{cfg.log}: all {len(run.ticks)} ticks reproduce the logged commands")
    if cfg.plot is not None:
        plot_trial(run, cfg.plot, cfg.trial)
        print(f"plot: {cfg.plot}")
    return 1 if differences else 0
