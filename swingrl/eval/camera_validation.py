"""`swingrl cameras validate`: the geometric camera model against rendered cameras and a real detector.

The geometric channel (``sim.cameras``) decides from geometry which tags a plate camera detects and adds Gaussian
pixel noise; its limits were a priori values. Here the same cameras are rendered (``sim.camera_render``: the tags
drawn on the payload, MuJoCo's offscreen renderer) and read by OpenCV's AprilTag detector
(``sim.tag_detection``) on frames of L3–L5 episodes of the declared range ``episodes.CAMERA_FRAMES`` played by
the prior, one frame every ``--every`` seconds:

1. **Fit** (the first ``--fit-episodes`` of each level): for every (frame, camera, tag) the geometry's view
   (``cameras.tag_views``: in the image, viewing angle, size, rays in sight, a cable across it) beside whether
   the detector found it. The limits (``max_view_angle_deg``, ``min_tag_pixels``, ``cables_break_tags``) are the
   ones whose detections agree best with the detector's, and ``pixel_noise`` is the RMS of the detected corners'
   error against the tags' true projections.
2. **Check** (the next ``--check-episodes``, frames the fit never saw): detection per tag, and the pose error of
   PnP (``cameras.estimate_pose``) from the detector's corners and from the fitted model's.

Writes ``summary.json`` (the fitted model, the agreement, the error distributions' quantiles), ``summary.md`` and
``errors.png`` (both error distributions and detection against viewing angle). ``tests/test_camera_validation.py``
holds the model's defaults to the committed fit.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from swingrl.episodes import BENCHMARK_SEED, CAMERA_FRAMES

ANGLE_GRID = np.arange(50.0, 90.0, 1.0)  # deg: the viewing-angle limits tried
SIZE_GRID = np.arange(4.0, 41.0, 1.0)  # px: the tag-size limits tried
GROSS_CORNER_ERROR = 3.0  # px: a corner further off is a misdetection, not noise (counted, left out of the RMS)
A_PRIORI = dict(pixel_noise=0.5, tag_shift_noise=0.0, tag_scale_noise=0.0, min_tag_pixels=16.0,
                max_view_angle_deg=70.0, cables_break_tags=False)  # the model before this fit, for comparison


@dataclass(frozen=True)
class ValidateConfig:
    out: Path = Path("results/camera_validation")
    """Folder for summary.json, summary.md and errors.png."""
    levels: tuple[str, ...] = ("L3", "L4", "L5")
    """Levels whose episodes give the frames (L3 and above: the rungs with a camera channel)."""
    fit_episodes: int = 4
    """Episodes per level whose frames fit the model (the first of the camera validation range)."""
    check_episodes: int = 4
    """Episodes per level whose frames check it (the next ones: frames the fit never saw)."""
    every: float = 1.0
    """Seconds between two validation frames of an episode."""
    seed: int = BENCHMARK_SEED
    """Seed of the episodes."""


@dataclass
class Frames:
    """Per (frame, camera, tag): the geometry's view and the detector's answer; per frame: the true pose and the
    poses and detections needed to compare the channels."""

    inside: list
    angle: list
    min_side: list
    in_sight: list
    crossed: list
    rendered: list  # bool: the detector found this tag
    frame: list  # frame number of each row
    corner_errors: list  # (4, 2) arrays, rendered corners − true projections, of detected tags
    true_pixels: list  # (4, 2) true corners of every row
    poses: list  # per frame: (true position (3,), true rotation (3, 3), rendered PoseEstimate | None)

    @classmethod
    def empty(cls) -> "Frames":
        return cls(*([] for _ in range(10)))


def collect(cfg: ValidateConfig, first: int, count: int) -> Frames:
    """Frames of episodes ``first`` … ``first + count - 1`` of every level: the geometry's views and the rendered
    detections (needs offscreen GL selected)."""
    from swingrl.agents.methods import make_agent
    from swingrl.levels import get_level
    from swingrl.rollout import play
    from swingrl.sim import cameras as cam
    from swingrl.sim.camera_render import CameraRenderer
    from swingrl.sim.env import HoistEnv
    from swingrl.sim.tag_detection import TagDetector

    cameras, tags = cam.plate_cameras(3), cam.tag_layout()
    detector, frames = TagDetector(tags), Frames.empty()
    for name in cfg.levels:
        level = get_level(name)
        env = HoistEnv(level)
        every = max(1, int(round(cfg.every / env.config.control_dt)))
        for episode in range(first, first + count):
            state = {}

            def capture():
                if env.core.t[0] % every:
                    return
                if "renderer" not in state:
                    state["renderer"] = CameraRenderer(env.scenario.physical, cameras, tags,
                                                       env.config.physics, env.config.end_effector)
                model, data = env.core.mj_data(0)
                scene = cam.scene_of(model, data)
                images = state["renderer"].render(data.qpos)
                number = len(frames.poses)
                found = []
                for c, (camera, image) in enumerate(zip(cameras, images)):
                    views = cam.tag_views(scene, camera, tags, None, model, data)
                    seen = {d.tag: d for d in detector.detect(image, c, camera.intrinsics)}
                    found += seen.values()
                    for k, tag in enumerate(tags):
                        frames.inside.append(bool(views.inside[k]))
                        frames.angle.append(float(views.view_angle_deg[k]))
                        frames.min_side.append(float(views.min_side[k]))
                        frames.in_sight.append(bool(views.in_sight[k]))
                        frames.crossed.append(bool(views.cable_crossed[k]))
                        frames.rendered.append(tag.id in seen)
                        frames.frame.append(number)
                        frames.true_pixels.append(views.pixels[k])
                        if tag.id in seen:
                            frames.corner_errors.append(seen[tag.id].corners - views.pixels[k])
                frames.poses.append((scene.payload_position, scene.payload_rotation,
                                     cam.estimate_pose(found, cameras, tags)))

            agent = make_agent("prior", level)
            play(env, agent, episode, cfg.seed, on_step=capture)
            if "renderer" in state:
                state["renderer"].close()
        env.close()
    return frames


def detected(arrays: dict[str, np.ndarray], cfg) -> np.ndarray:
    """The geometric model's detections of every row under ``cfg``'s limits (``TagViews.detected`` over all rows)."""
    from swingrl.sim.cameras import TagViews

    return TagViews(None, arrays["inside"], arrays["angle"], arrays["min_side"], arrays["in_sight"],
                    arrays["crossed"], None).detected(cfg)


def agreement(model: np.ndarray, rendered: np.ndarray) -> dict[str, float]:
    """How far the model's detections match the detector's: over every (frame, camera, tag) and over those that
    either found (the stricter figure: rows that neither finds do not count)."""
    either = model | rendered
    same = model == rendered
    return {"all": float(same.mean()), "either": float(same[either].mean()) if either.any() else 1.0,
            "model_only": int((model & ~rendered).sum()), "rendered_only": int((rendered & ~model).sum()),
            "both": int((model & rendered).sum()), "rows": int(len(model))}


def fit(frames: Frames) -> tuple:
    """The limits that agree best with the detector on ``frames``, and the pixel noise of its corners."""
    from swingrl.sim.cameras import CameraModelConfig

    arrays = arrays_of(frames)
    prior = CameraModelConfig(**A_PRIORI)
    best = None
    for cables in (False, True):
        for angle in ANGLE_GRID:
            for size in SIZE_GRID:
                limits = replace(prior, max_view_angle_deg=float(angle), min_tag_pixels=float(size),
                                 cables_break_tags=cables)
                score = agreement(detected(arrays, limits), arrays["rendered"])["either"]
                # Among equal scores the limits nearest the a priori ones: a limit that no frame tests stays put.
                distance = abs(angle - prior.max_view_angle_deg) / 10.0 + abs(size - prior.min_tag_pixels) / 4.0
                key = (round(score, 12), -distance)
                if best is None or key > best[0]:
                    best = (key, float(angle), float(size), cables)
    best = (best[0][0], *best[1:])
    noise = corner_noise(frames)
    cfg = CameraModelConfig(pixel_noise=noise["corner"], tag_shift_noise=noise["shift"], tag_scale_noise=noise["scale"],
                            min_tag_pixels=best[2], max_view_angle_deg=best[1], cables_break_tags=best[3])
    factor, rendered_median = noise_factor(frames, cfg)
    cfg = replace(cfg, pixel_noise=round(factor * noise["corner"], 2), tag_shift_noise=round(factor * noise["shift"], 2),
                  tag_scale_noise=round(factor * noise["scale"], 2))
    return cfg, {**noise, "factor": factor, "rendered_median_position_mm": 1000.0 * rendered_median,
                 "fit_agreement_either": best[0]}


def noise_factor(frames: Frames, cfg, seed: int = 0) -> tuple[float, float]:
    """The factor on all three noise terms that gives the model's poses the rendered poses' median position error
    on ``frames`` (bisection in log scale), and that median. The corners' split into tag and corner terms sets
    the noise's shape; what the split leaves out (errors shared by a camera's tags, gross misdetections, a
    steep tag's larger error) sets its size."""
    rendered = float(np.median(pose_errors(frames, cfg, seed)["rendered"]["position"]))
    low, high = math.log(0.25), math.log(16.0)
    for _ in range(14):
        mid = 0.5 * (low + high)
        k = math.exp(mid)
        trial = replace(cfg, pixel_noise=k * cfg.pixel_noise, tag_shift_noise=k * cfg.tag_shift_noise,
                        tag_scale_noise=k * cfg.tag_scale_noise)
        if np.median(pose_errors(frames, trial, seed)["model"]["position"]) < rendered:
            low = mid
        else:
            high = mid
    return math.exp(0.5 * (low + high)), rendered


def corner_noise(frames: Frames) -> dict:
    """The detector's corner errors split as ``cameras.noisy_corners`` draws them: per tag a common shift (σ per
    axis) and a common radial scale (σ), and each corner's own rest (σ per axis). Tags with a corner off by more
    than ``GROSS_CORNER_ERROR`` are misdetections: counted, left out."""
    if not frames.corner_errors:
        return {"corner": 0.0, "shift": 0.0, "scale": 0.0, "tags": 0, "gross": 0}
    errors = np.stack(frames.corner_errors)  # (n, 4, 2)
    pixels = np.stack([p for p, found in zip(frames.true_pixels, frames.rendered) if found])
    gross = np.abs(errors).max(axis=(1, 2)) > GROSS_CORNER_ERROR
    errors, pixels = errors[~gross], pixels[~gross]
    shift = errors.mean(axis=1)
    outward = pixels - pixels.mean(axis=1, keepdims=True)
    outward /= np.linalg.norm(outward, axis=2, keepdims=True)
    rest = errors - shift[:, None]
    scale = np.einsum("nki,nki->nk", rest, outward).mean(axis=1)
    rest = rest - scale[:, None, None] * outward
    # The corners' own noise leaks into the per-tag means: σ² of a mean of 4 corners (8 values for a scale's
    # projection onto 4 unit vectors: 4) is σ_c²/4; and a residual keeps 1 − 3/8 of σ_c² (3 of 8 freedoms fitted).
    corner_var = float(np.mean(rest ** 2)) / (1.0 - 3.0 / 8.0)
    shift_var = max(0.0, float(np.mean(shift ** 2)) - corner_var / 4.0)
    scale_var = max(0.0, float(np.mean(scale ** 2)) - corner_var / 4.0)
    return {"corner": math.sqrt(corner_var), "shift": math.sqrt(shift_var), "scale": math.sqrt(scale_var),
            "tags": int(len(errors)), "gross": int(gross.sum())}


def arrays_of(frames: Frames) -> dict[str, np.ndarray]:
    """The per-row lists of ``frames`` as arrays (the flags as bool)."""
    flags = ("inside", "in_sight", "crossed", "rendered")
    return {name: np.asarray(getattr(frames, name), dtype=bool if name in flags else None)
            for name in ("inside", "angle", "min_side", "in_sight", "crossed", "rendered", "frame")}


def _rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, 0.5 * (np.trace(a.T @ b) - 1.0)))))


def pose_errors(frames: Frames, cfg, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """Position (m) and rotation (deg) errors of the rendered channel's and the model's poses, frame by frame
    (frames where a channel has no pose are left out of its errors and counted as lost)."""
    from swingrl.sim import cameras as cam

    cameras, tags = cam.plate_cameras(3), cam.tag_layout()
    arrays = arrays_of(frames)
    model_seen = detected(arrays, cfg)
    rng = np.random.default_rng([seed, 29])
    out = {"rendered": {"position": [], "rotation": [], "lost": 0}, "model": {"position": [], "rotation": [], "lost": 0}}
    per_camera = len(tags)
    for number, (position, rotation, rendered_pose) in enumerate(frames.poses):
        rows = np.flatnonzero(arrays["frame"] == number)
        detections = [cam.TagDetection(int((r - rows[0]) // per_camera), tags[(r - rows[0]) % per_camera].id,
                                       cam.noisy_corners(frames.true_pixels[r], cfg, rng))
                      for r in rows if model_seen[r]]
        model_pose = cam.estimate_pose(detections, cameras, tags)
        for key, pose in (("rendered", rendered_pose), ("model", model_pose)):
            if pose is None:
                out[key]["lost"] += 1
                continue
            out[key]["position"].append(float(np.linalg.norm(pose.position - position)))
            out[key]["rotation"].append(_rotation_error_deg(pose.rotation, rotation))
    for entry in out.values():
        entry["position"], entry["rotation"] = np.asarray(entry["position"]), np.asarray(entry["rotation"])
    return out


def _quantiles(values: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    if len(values) == 0:
        return {}
    return {f"p{q}": float(np.percentile(values, q) * scale) for q in (10, 50, 90, 99)}


def figure(path: Path, errors: dict, frames: Frames, cfg) -> None:
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arrays = arrays_of(frames)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for key, label in (("rendered", "rendered + detector"), ("model", "geometric model")):
        for ax, name, scale, unit in ((axes[0], "position", 1000.0, "mm"), (axes[1], "rotation", 1.0, "deg")):
            values = np.sort(errors[key][name] * scale)
            ax.plot(values, np.linspace(0, 1, len(values), endpoint=False) + 1 / max(len(values), 1), label=label)
            ax.set_xlabel(f"{name} error ({unit})")
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    axes[0].set_ylabel("fraction of frames")
    axes[0].legend(loc="lower right")
    model = detected(arrays, cfg)
    bins = np.arange(0.0, 95.0, 5.0)
    rows = arrays["inside"] & arrays["in_sight"]
    centres, rendered_rate, model_rate = [], [], []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = rows & (arrays["angle"] >= lo) & (arrays["angle"] < hi)
        if sel.sum() >= 5:
            centres.append(0.5 * (lo + hi))
            rendered_rate.append(arrays["rendered"][sel].mean())
            model_rate.append(model[sel].mean())
    axes[2].plot(centres, rendered_rate, "o-", label="rendered + detector")
    axes[2].plot(centres, model_rate, "s--", label="geometric model")
    axes[2].set_xlabel("viewing angle (deg)")
    axes[2].set_ylabel("tags detected (in image, in sight)")
    axes[2].legend(loc="lower left")
    fig.suptitle("Check frames: the geometric camera model against rendered cameras read by OpenCV")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(cfg: ValidateConfig) -> int:
    from swingrl.sim.render import use_offscreen_gl

    if cfg.fit_episodes < 1 or cfg.check_episodes < 1:
        raise ValueError("--fit-episodes and --check-episodes must be at least 1")
    if not cfg.every > 0:
        raise ValueError(f"--every must be a positive time in seconds, got {cfg.every}")
    if cfg.fit_episodes + cfg.check_episodes > len(CAMERA_FRAMES):
        raise ValueError(f"the camera validation range holds {len(CAMERA_FRAMES)} episodes per level")
    from swingrl.levels import get_level

    for name in cfg.levels:
        get_level(name)  # a bad level name is reported before any rendering
    use_offscreen_gl()
    from swingrl.sim.cameras import CameraModelConfig, tag_layout

    fit_frames = collect(cfg, CAMERA_FRAMES.start, cfg.fit_episodes)
    fitted, noise = fit(fit_frames)
    check_frames = collect(cfg, CAMERA_FRAMES.start + cfg.fit_episodes, cfg.check_episodes)
    arrays = arrays_of(check_frames)
    summary = {"command": "swingrl cameras validate", "config": {k: (str(v) if isinstance(v, Path) else v)
                                                                for k, v in asdict(cfg).items()},
               "fit": {"frames": len(fit_frames.poses), "model": asdict(fitted), **noise},
               "check": {"frames": len(check_frames.poses)}}
    for name, model_cfg in (("fitted", fitted), ("a priori", CameraModelConfig(**A_PRIORI))):
        seen = detected(arrays, model_cfg)
        errors = pose_errors(check_frames, model_cfg, cfg.seed)
        entry = {"model": asdict(model_cfg), "detection": agreement(seen, arrays["rendered"])}
        tags = len(tag_layout())
        tag_of_row = np.arange(len(seen)) % tags  # rows run (frame, camera, tag)
        entry["per_tag"] = {str(t): agreement(seen[tag_of_row == t], arrays["rendered"][tag_of_row == t])
                            for t in range(tags)}
        for key in ("rendered", "model"):
            entry[key] = {"position_mm": _quantiles(errors[key]["position"], 1000.0),
                          "rotation_deg": _quantiles(errors[key]["rotation"]), "lost": errors[key]["lost"]}
        entry["median_position_ratio"] = (entry["model"]["position_mm"]["p50"]
                                          / entry["rendered"]["position_mm"]["p50"])
        summary["check"][name] = entry
        if name == "fitted":
            out = Path(cfg.out)
            out.mkdir(parents=True, exist_ok=True)
            figure(out / "errors.png", errors, check_frames, model_cfg)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(report(summary))
    print(report(summary))
    return 0


def report(summary: dict) -> str:
    fit_part, check = summary["fit"], summary["check"]
    m = fit_part["model"]
    lines = ["# The geometric camera model against rendered cameras", "",
             f"`{summary['command']}` · fit on {fit_part['frames']} frames, checked on {check['frames']} others "
             f"(levels {', '.join(summary['config']['levels'])}, one frame every {summary['config']['every']} s, "
             "three cameras).", "",
             f"Fitted: corner noise {m['pixel_noise']} px, per-tag shift {m['tag_shift_noise']} px and scale "
             f"{m['tag_scale_noise']} px (from {fit_part['tags']} detected tags; {fit_part['gross']} with a corner "
             f"off by more than {GROSS_CORNER_ERROR} px left out; the three scaled by {fit_part['factor']:.2f} to the "
             f"rendered poses' median position error, {fit_part['rendered_median_position_mm']:.2f} mm), viewing angle ≤ "
             f"{m['max_view_angle_deg']:.0f}°, tag side ≥ {m['min_tag_pixels']:.0f} px, a cable across a tag "
             f"{'hides it' if m['cables_break_tags'] else 'does not hide it'}.", "",
             "| model | detection identical (all rows) | identical (rows either found) | model only | rendered only "
             "| median position error, model / rendered (mm) | ratio | median rotation error, model / rendered "
             "(deg) |", "|---|---|---|---|---|---|---|---|"]
    for name in ("fitted", "a priori"):
        e = check[name]
        d = e["detection"]
        lines.append(f"| {name} | {100 * d['all']:.1f} % | {100 * d['either']:.1f} % | {d['model_only']} | "
                     f"{d['rendered_only']} | {e['model']['position_mm']['p50']:.2f} / "
                     f"{e['rendered']['position_mm']['p50']:.2f} | {e['median_position_ratio']:.2f} | "
                     f"{e['model']['rotation_deg']['p50']:.3f} / {e['rendered']['rotation_deg']['p50']:.3f} |")
    e = check["fitted"]["per_tag"]
    lines += ["", "Per tag, fitted model, check frames (ids 0–3 top, 4–7 sides):", "",
              "| tag | found by both | model only | rendered only | identical (rows either found) |",
              "|---|---|---|---|---|"]
    for t, d in e.items():
        seen = d["both"] + d["model_only"] + d["rendered_only"]
        share = f"{100 * d['either']:.1f} %" if seen else "– (never in view)"
        lines.append(f"| {t} | {d['both']} | {d['model_only']} | {d['rendered_only']} | {share} |")
    lines += ["", "![errors](errors.png)", ""]
    return "\n".join(lines)
