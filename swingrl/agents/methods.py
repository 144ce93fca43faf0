"""The paper's methods as compositions (DESIGN.md, method table): name → factory of an :class:`Agent`.

A method is registered once with :func:`register`; the evaluation harness and the CLI only ever call
:func:`make_agent`, so a learned method (``residual-rl``, ``swingrl``, ``swingrl-no-wm``, ``prior-wm``,
``swingrl-no-curriculum``, ``swingrl-no-residual``) plugs in by registering a factory that loads its checkpoint.
Classical controllers are tuned once and identical on every level; the level is passed so that learned methods can
pick level-dependent pieces. Every factory receives the :class:`EnvConfig` of the env the agent will run in, and
builds every piece for its control period and actuation limits (a learned piece trained for another period refuses
to load). A learned method also refuses an artifact trained as another method, so a row's name says how its policy
was trained.

:func:`assemble` is the one place the prior-based agents (prior, prior-wm, SwingRL and its ablations, Residual-RL)
are put together from their parts; the registered methods, the trainer's simulations and its validation all call
it, so each gets the env's control period in every piece."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from swingrl.agents.base import Agent
from swingrl.agents.estimators import HoldLast
from swingrl.agents.mpc import MPC
from swingrl.agents.pid import PID
from swingrl.agents.prior import AntiSwingPrior, PriorConfig
from swingrl.artifacts import SHIPPED_CHECKPOINTS
from swingrl.levels import Level, get_level
from swingrl.sim.config import EnvConfig

if TYPE_CHECKING:  # torch only when a learned part is asked for
    from swingrl.agents.base import Residual
    from swingrl.agents.residual import ResidualActor
    from swingrl.agents.world_model import StepModel, WorldModel

Factory = Callable[[Level, Path | None, EnvConfig], Agent]  # (level, checkpoint or None, env config) -> Agent


@dataclass(frozen=True)
class Method:
    name: str
    build: Factory  # (level, checkpoint directory or None, env config) -> Agent
    needs_checkpoint: bool
    description: str
    default_checkpoint: Path | None = None  # used when no checkpoint is given


METHODS: dict[str, Method] = {}


def register(name: str, description: str, needs_checkpoint: bool = False,
             default_checkpoint: Path | None = None) -> Callable[[Factory], Factory]:
    """Decorator adding a factory to the registry under ``name``."""

    def add(build: Factory) -> Factory:
        if name in METHODS:
            raise ValueError(f"method {name!r} is already registered")
        METHODS[name] = Method(name, build, needs_checkpoint, description, default_checkpoint)
        return build

    return add


def method_names() -> tuple[str, ...]:
    return tuple(METHODS)


def make_agent(name: str, level: str | Level = "L0", checkpoint: str | Path | None = None,
               env_config: EnvConfig | None = None) -> Agent:
    """A fresh agent of method ``name`` for ``level`` and an env built with ``env_config`` (default: EnvConfig()).

    Learned methods need their ``checkpoint`` directory (default: the shipped one)."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods are {', '.join(METHODS)}")
    method = METHODS[name]
    if method.needs_checkpoint and checkpoint is None:
        if method.default_checkpoint is None or not method.default_checkpoint.is_dir():
            raise ValueError(f"method {name!r} needs a checkpoint directory (the shipped one, "
                             f"{method.default_checkpoint}, is missing)")
        checkpoint = method.default_checkpoint
    if not method.needs_checkpoint and checkpoint is not None:
        raise ValueError(f"method {name!r} has no learned parts; it takes no checkpoint")
    return method.build(get_level(level), None if checkpoint is None else Path(checkpoint), env_config or EnvConfig())


def assemble(env: EnvConfig, world_model: WorldModel | StepModel | None = None,
             actor: ResidualActor | Residual | None = None, prior: PriorConfig | None = None,
             kinematic_height: bool = False) -> Agent:
    """The anti-swing prior for ``env`` (its gains ``prior``, default the tuned ones), with the world model as its
    estimator (hold-last without one) and a residual (none without one): a = G(u_base + a_res).

    ``world_model``: a ``WorldModel`` or any ``StepModel`` with its step (e.g. ONNX Runtime in a deployment
    bundle); ``actor``: a trained ``ResidualActor`` (its squashed mean is the residual) or any ``Residual``
    (e.g. the bundle's ONNX actor). Every agent over the prior is built here, so every estimator gets the env's
    control period. ``kinematic_height`` (``swingrl-descent``): the world model's estimate takes its height from the
    end effector's kinematics (``agents.height``)."""
    estimator = HoldLast()
    if kinematic_height and world_model is None:
        raise ValueError("the kinematic height refines a world model's estimate; give the world model too")
    if world_model is not None:
        from swingrl.agents.world_model import WorldModelEstimator

        estimator = WorldModelEstimator(world_model, control_dt=env.control_dt, kinematic_height=kinematic_height)
    residual = actor
    if actor is not None and not hasattr(actor, "act"):  # a network, not a Residual yet
        from swingrl.agents.residual import ResidualPolicy

        residual = ResidualPolicy(actor)
    return Agent(estimator, AntiSwingPrior(prior or PriorConfig(), env=env), residual)


@register("pid", "hold-last estimator + PID on the payload position error")
def _pid(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return Agent(HoldLast(), PID(env=env))


@register("mpc", "hold-last estimator + MPC on the nominal pendulum model")
def _mpc(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return Agent(HoldLast(), MPC(env=env))


@register("prior", "hold-last estimator + anti-swing prior, no residual")
def _prior(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return assemble(env)


@register("prior-wm", "world-model estimator (checkpoints/wm_l4, trained offline on prior rollouts) + anti-swing "
                      "prior, no residual",
          needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "wm_l4")
def _prior_wm(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    from swingrl.agents.world_model import load_artifact  # torch only when asked for

    return assemble(env, world_model=load_artifact(checkpoint)[0])


def reported_as(training: dict) -> tuple[str, ...]:
    """The method names under which a policy trained with this training config may be reported: a record's method
    name must say how its policy was trained (a --no-curriculum policy is never a "swingrl" row)."""
    if training.get("method") in ("residual-rl", "swingrl-descent"):
        return (training["method"],)
    return (("swingrl", "swingrl-no-wm", "swingrl-no-residual") if training.get("curriculum", True)
            else ("swingrl-no-curriculum",))


def _residual_agent(checkpoint: Path, env: EnvConfig, with_world_model: bool, method: str,
                    with_residual: bool = True) -> Agent:
    """The prior with a trained residual policy (a = G(u_base + a_res)); the estimator is the artifact's world
    model or hold-last. Without the residual it is the prior alone on the artifact's world model."""
    from swingrl.agents.residual import load_policy  # torch only when asked for

    actor, world_model, art = load_policy(checkpoint)
    allowed = reported_as(art.config.get("training", {}))
    if method not in allowed:
        raise ValueError(f"{checkpoint} holds a policy trained as {' / '.join(allowed)}, not {method}; "
                         f"evaluate it with --methods {allowed[0]}")
    if with_world_model and world_model is None:
        raise ValueError(f"{checkpoint} holds no world model, which {method} needs (a damaged artifact?)")
    return assemble(env, world_model if with_world_model else None, actor if with_residual else None,
                    kinematic_height=method == "swingrl-descent")


@register("swingrl", "world model (trained online) + anti-swing prior + recurrent residual policy (the paper's method)",
          needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "swingrl")
def _swingrl(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return _residual_agent(checkpoint, env, with_world_model=True, method="swingrl")


@register("swingrl-no-wm", "SwingRL's residual policy with hold-last instead of its world model (Table III(b) w/o WM)",
          needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "swingrl")
def _swingrl_no_wm(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return _residual_agent(checkpoint, env, with_world_model=False, method="swingrl-no-wm")


@register("swingrl-no-residual",
          "SwingRL with its residual switched off: its own world model + the anti-swing prior (Table III(a) w/o "
          "residual)", needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "swingrl")
def _swingrl_no_residual(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return _residual_agent(checkpoint, env, with_world_model=True, method="swingrl-no-residual", with_residual=False)


@register("residual-rl", "hold-last + anti-swing prior + residual policy trained without a world model (baseline)",
          needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "residual_rl")
def _residual_rl(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return _residual_agent(checkpoint, env, with_world_model=False, method="residual-rl")


@register("swingrl-descent",
          "beyond the paper: SwingRL trained on through stage 3 (to L6 Storm) whose policy also commands the descent "
          "inside a safety envelope on the estimate's forecast, its height from the end effector's kinematics "
          "(`swingrl train --method swingrl-descent`)",
          needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "swingrl_descent")
def _swingrl_descent(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return _residual_agent(checkpoint, env, with_world_model=True, method="swingrl-descent")


@register("swingrl-no-curriculum",
          "SwingRL trained without the stage-1 curriculum (`swingrl train --no-curriculum`; Table III(a) w/o "
          "curriculum)",
          needs_checkpoint=True, default_checkpoint=SHIPPED_CHECKPOINTS / "swingrl_no_curriculum")
def _swingrl_no_curriculum(level: Level, checkpoint: Path | None, env: EnvConfig) -> Agent:
    return _residual_agent(checkpoint, env, with_world_model=True, method="swingrl-no-curriculum")
