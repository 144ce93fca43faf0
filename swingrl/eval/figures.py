"""Fig. 4's counterpart for `swingrl reproduce`: one L5 episode per method as ten time-sampled frames and its
swing envelope (``OUT/fig4/``), rendered offscreen in a fresh process (MuJoCo reads ``MUJOCO_GL`` when imported)."""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from rich.console import Console

from swingrl.eval.experiments import FIG3_METHODS, FIG4_DIR, FIG4_EPISODE, FIG4_LEVEL, ReproduceConfig, read_json

def figure4(cfg: ReproduceConfig, missing: dict[str, str], console: Console) -> None:
    """One L5 episode per method as ten time-sampled frames, and its swing envelope (OUT/fig4/)."""
    folder = cfg.out / FIG4_DIR
    status = read_json(folder / "status.json", {})
    methods = [m for m in FIG3_METHODS if m not in missing]
    if status.get("rendered") and status.get("methods") and list(status["methods"]) == methods \
            and (folder / "strip.png").exists():
        return  # resumed: drawn before
    import mujoco

    from swingrl.eval.render import MissingLibraryError, episode_frames  # a light module: the child imports it first

    folder.mkdir(parents=True, exist_ok=True)
    console.print(f"reproduce: Fig. 4: rendering {FIG4_LEVEL} episode {FIG4_EPISODE} for {', '.join(methods)}")
    runs, status = {}, {"rendered": False, "reason": "none of the methods has a checkpoint"}
    # A fresh process: MUJOCO_GL is read when mujoco is imported, and this one imported it long ago.
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        try:
            for method in methods:
                runs[method] = pool.submit(episode_frames, method, FIG4_LEVEL, FIG4_EPISODE, cfg.seed, count=10,
                                           checkpoint=cfg.checkpoints.get(method)).result()
        except (MissingLibraryError, mujoco.FatalError, BrokenProcessPool) as err:  # no OSMesa, no GL context, a crash
            runs, status = {}, {"rendered": False, "reason": f"{type(err).__name__}: {err}"}
    if runs:
        _strip_figure(runs).savefig(folder / "strip.png", dpi=110)
        status = {"rendered": True, "level": FIG4_LEVEL, "episode": FIG4_EPISODE, "seed": cfg.seed,
                  "methods": {m: {"outcome": r["outcome"], "steps": int(r["swing_offset"].shape[0] - 1),
                                  "max_swing_offset_mm": round(1e3 * float(_radius(r["swing_offset"]).max()), 1)}
                              for m, r in runs.items()}}
    (folder / "status.json").write_text(json.dumps(status, indent=2) + "\n", encoding="utf-8")


def _radius(offsets):
    import numpy as np

    return np.linalg.norm(offsets, axis=1)


def _strip_figure(runs: dict[str, dict]):
    """A row per method: ten frames, then the swing envelope (the horizontal swing offset, top view, from light to
    dark over time, the ten sampled instants marked)."""
    import numpy as np
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 1.45 * len(runs)), layout="constrained")
    grid = fig.subplots(len(runs), 11, squeeze=False, gridspec_kw={"width_ratios": [1] * 10 + [1.2]})
    limit = 1e3 * max(float(_radius(r["swing_offset"]).max()) for r in runs.values()) * 1.1 or 1.0
    for row, (method, run) in zip(grid, runs.items()):
        for ax, frame, step in zip(row[:10], run["frames"], run["steps"]):
            ax.imshow(frame)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_xlabel(f"{step * run['dt']:.1f} s", fontsize=6, labelpad=1)
        row[0].set_ylabel(f"{method}\n{run['outcome']}", fontsize=7)
        r = 1e3 * run["swing_offset"]
        ax = row[10]
        ax.scatter(r[:, 0], r[:, 1], c=np.linspace(0.15, 1.0, len(r)), cmap="Blues", vmin=0, vmax=1, s=4)
        ax.scatter(r[run["steps"], 0], r[run["steps"], 1], facecolors="none", edgecolors="C3", s=14, linewidths=0.7)
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=5)
        ax.set_title("swing envelope r (mm)", fontsize=6)
    return fig

