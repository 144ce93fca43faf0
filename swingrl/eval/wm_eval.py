"""`swingrl eval-wm`: how well each estimator reconstructs the current payload state, by observation age.

Held-out episodes (the paired benchmark indices, disjoint from the world model's training indices) are rolled
with the same data controller as training, then every estimator is replayed causally on the recorded
observations and commands. At each step its estimate ŝ_t is compared with the privileged true state s_t on the
payload (camera) entries, rows 1–3 of the state table:

* ``rmse`` — root mean square of the error in units of ``spaces.STATE_SCALE`` over those 10 entries;
* ``position_rmse_mm`` — RMS horizontal payload-position error in mm.

Estimators: the world model, hold-last (the newest packet as it is), and constant-velocity extrapolation (the
packet's payload moved at its captured velocity for τ periods). Results are written as JSON (per age bin and
estimator), a Markdown table and a PNG.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro
from rich.console import Console
from rich.progress import Progress

from swingrl import spaces
from swingrl.agents.estimators import ConstantVelocity, HoldLast
from swingrl.agents.methods import METHODS
from swingrl.agents.world_model import WorldModelEstimator, load_step_model
from swingrl.eval.evaluate import progress_bars
from swingrl.options import MaybeStr
from swingrl.sim.config import EnvConfig
from swingrl.wm_data import CollectConfig, RecordedEpisode, collect_episodes

AGE_BINS = tuple(range(1, 10)) + (10,)  # the last bin holds every age >= 10


def replay(estimator, episode: RecordedEpisode) -> np.ndarray:
    """The estimator's ŝ_t at every step of a recorded episode, (T+1, 15), fed causally."""
    estimates = np.empty_like(episode.true_state)
    estimator.reset(episode.observation(0))
    for t in range(episode.length + 1):
        estimates[t] = estimator.estimate(episode.observation(t))
        estimator.record_command(episode.command[t])
    return estimates


def errors_by_age(estimates: list[np.ndarray], episodes: list[RecordedEpisode]) -> dict[str, list]:
    """Per age bin: sample count, normalised RMSE over the payload entries, payload-position RMSE (mm)."""
    est = np.concatenate(estimates)
    truth = np.concatenate([e.true_state for e in episodes])
    ages = np.concatenate([e.observation_age for e in episodes])
    normalised = (est - truth)[:, spaces.CAMERA] / spaces.STATE_SCALE[spaces.CAMERA]
    position = np.linalg.norm((est - truth)[:, spaces.PAYLOAD_OFFSET], axis=1)
    rows = {"samples": [], "rmse": [], "position_rmse_mm": []}
    for i, age in enumerate(AGE_BINS):
        in_bin = ages >= age if i == len(AGE_BINS) - 1 else ages == age
        n = int(in_bin.sum())
        rows["samples"].append(n)
        rows["rmse"].append(float(np.sqrt(np.mean(normalised[in_bin] ** 2))) if n else float("nan"))
        rows["position_rmse_mm"].append(float(1e3 * np.sqrt(np.mean(position[in_bin] ** 2))) if n else float("nan"))
    return rows


def markdown_table(results: dict) -> str:
    names = list(results["estimators"])
    head = ("| age (steps) | samples | " + " | ".join(f"{n} RMSE" for n in names) + " | "
            + " | ".join(f"{n} pos. (mm)" for n in names) + " |")
    lines = [head, "|" + "---|" * (2 + 2 * len(names))]
    for i, age in enumerate(AGE_BINS):
        label = f"{age}+" if i == len(AGE_BINS) - 1 else str(age)
        best = min(names, key=lambda n: results["estimators"][n]["rmse"][i])
        cells = [f"**{r:.3f}**" if n == best else f"{r:.3f}"
                 for n in names for r in [results["estimators"][n]["rmse"][i]]]
        cells += [f"{results['estimators'][n]['position_rmse_mm'][i]:.1f}" for n in names]
        lines.append(f"| {label} | {results['samples'][i]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, rows in results["estimators"].items():
        axes[0].plot(AGE_BINS, rows["rmse"], marker="o", label=name)
        axes[1].plot(AGE_BINS, rows["position_rmse_mm"], marker="o", label=name)
    for ax, ylabel in zip(axes, ("payload-entry RMSE (× state scale)", "payload position RMSE (mm)")):
        ax.set_xlabel("observation age τ (control steps; last point: ≥ 10)")
        ax.set_ylabel(ylabel)
        ax.set_xticks(AGE_BINS)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"State-estimate error vs observation age, {', '.join(results['levels'])}, "
                 f"{results['episodes']} held-out episodes")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@dataclass(frozen=True)
class EvalWMConfig:
    """Prediction error vs observation age: world model vs hold-last vs constant velocity."""

    checkpoint: MaybeStr = None
    """World-model artifact directory; default: the shipped one (the prior-wm method's), from any directory."""
    out: str = "runs/wm_eval"
    seed: int = 0  # benchmark seed of the held-out episodes
    collect: Annotated[CollectConfig, tyro.conf.OmitArgPrefixes] = field(
        default_factory=lambda: CollectConfig(levels=("L4",), episodes=128, first_episode=0))


def evaluate(cfg: EvalWMConfig, progress: Progress | None = None) -> dict:
    """The error table of ``cfg``; ``progress`` (default: none shown) shows a bar per level collected and per
    estimator replayed, started after the checks so that a bad argument is reported alone."""
    if cfg.collect.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {cfg.collect.episodes}")
    if not cfg.collect.levels:
        raise ValueError("no levels given (e.g. --levels L4)")
    shipped = METHODS["prior-wm"].default_checkpoint
    checkpoint = cfg.checkpoint or str(shipped)
    model, model_config = load_step_model(checkpoint)
    train_first = model_config["training"]["collect"]["first_episode"]
    train_last = train_first + model_config["training"]["collect"]["episodes"] - 1
    if cfg.collect.first_episode <= train_last and train_first <= cfg.collect.first_episode + cfg.collect.episodes - 1:
        raise ValueError(f"evaluation episodes {cfg.collect.first_episode}…"
                         f"{cfg.collect.first_episode + cfg.collect.episodes - 1} overlap the training episodes "
                         f"{train_first}…{train_last}; choose --collect.first-episode outside that range")
    control_dt = EnvConfig().control_dt  # the episodes collect_episodes plays
    estimators = {"world model": WorldModelEstimator(model, control_dt=control_dt), "hold-last": HoldLast(),
                  "const. velocity": ConstantVelocity(control_dt)}
    per_estimator = {}
    with progress or Progress(disable=True) as bars:
        episodes = collect_episodes(cfg.collect, cfg.seed, bars)
        for name, estimator in estimators.items():
            task = bars.add_task(f"replay {name}", total=len(episodes))
            estimates = []
            for episode in episodes:
                estimates.append(replay(estimator, episode))
                bars.advance(task)
            per_estimator[name] = errors_by_age(estimates, episodes)
    samples = per_estimator["world model"]["samples"]
    results = {
        "checkpoint": cfg.checkpoint or f"shipped ({shipped.relative_to(shipped.parents[1])})",
        "levels": list(cfg.collect.levels), "episodes": len(episodes),
        "control_steps": int(sum(e.length + 1 for e in episodes)), "age_bins": list(AGE_BINS), "samples": samples,
        "estimators": {name: {k: v for k, v in rows.items() if k != "samples"} for name, rows in per_estimator.items()},
        "config": asdict(cfg),
    }
    wm = np.array(results["estimators"]["world model"]["rmse"])
    others = [np.array(results["estimators"][n]["rmse"]) for n in ("hold-last", "const. velocity")]
    results["world_model_best_at_every_age"] = bool(all(np.all(wm < o) for o in others))
    return results


def main(cfg: EvalWMConfig) -> int:
    results = evaluate(cfg, progress_bars(Console(stderr=True)))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "wm_eval.json").write_text(json.dumps(results, indent=2) + "\n")
    table = markdown_table(results)
    (out / "wm_eval.md").write_text(table + "\n")
    plot(results, out / "wm_eval.png")
    print(table)
    verdict = "yes" if results["world_model_best_at_every_age"] else "NO"
    print(f"\nworld model better than hold-last and constant velocity at every age >= 1: {verdict}")
    print(f"results in {out}/wm_eval.{{json,md,png}}")
    return 0
