"""The methods as data: one :class:`MethodSpec` per method, one registry, one place agents are assembled.

A method is a composition (DESIGN.md, method table): an estimator (hold-last, or the world model, its height
optionally from the end effector's kinematics), a controller (PID, MPC, or the anti-swing prior with the gate G)
and an optional residual policy (the velocity residual, or with swingrl-descent's descent command too), plus, for
a learned method, the artifact it loads, how that artifact was trained (the training method and the curriculum
schedule: a row's name must say how its policy was trained), its report label and the command that makes it.
Everything that depends on a method (the agents here, the trainer, its validation, the deployment bundle's
composition, ``swingrl reproduce``, the sweep, the benchmarks, the CLI) reads its spec from :data:`METHODS`; no
other module compares a method's name (``tests/test_methods.py`` reads the code to hold that).

A new method is one :func:`register` call (a new controller: :func:`register_controller` first) plus its
artifact, if it learns anything: docs/new_method.md shows a worked example. Every agent is built for the
:class:`EnvConfig` of the env it will run in (control period, actuation limits: a learned piece trained for
another period refuses to load) by :func:`assemble`; :func:`make_agent` builds a method's agent by name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from swingrl.agents.base import Agent, Controller
from swingrl.agents.descent import DescentEnvelope, EnvelopeController
from swingrl.agents.estimators import HoldLast
from swingrl.agents.height import KinematicHeightEstimator
from swingrl.agents.mpc import MPC
from swingrl.agents.pid import PID
from swingrl.agents.prior import AntiSwingPrior, PriorConfig
from swingrl.artifacts import SHIPPED_CHECKPOINTS
from swingrl.levels import Level, get_level
from swingrl.sim.config import EnvConfig

if TYPE_CHECKING:
    from swingrl.agents.base import Residual
    from swingrl.agents.residual import NumpyActor
    from swingrl.agents.world_model import OnlineModel, StepModel

Estimator = Literal["hold-last", "world-model"]
Height = Literal["camera", "kinematic"]  # where ŝ_t's height comes from (kinematic: agents.height)
ResidualKind = Literal["none", "velocity", "velocity+descent"]
ArtifactKind = Literal["policy", "world-model"]  # swingrl.agents.residual.POLICY_ARTIFACT / world_model.ARTIFACT_KIND
Recipe = Literal["curriculum", "no-curriculum", "descent"]  # swingrl.rl.curriculum.SCHEDULES
PRIOR = "anti-swing-prior"

CONTROLLERS: dict[str, Callable[[EnvConfig], Controller]] = {  # name -> the controller for an env
    "pid": lambda env: PID(env=env),
    "mpc": lambda env: MPC(env=env),
    PRIOR: lambda env: AntiSwingPrior(PriorConfig(), env=env),
}


@dataclass(frozen=True)
class MethodSpec:
    """One method of the method table, as data."""

    name: str
    description: str
    controller: str = PRIOR  # a key of CONTROLLERS
    estimator: Estimator = "hold-last"
    height: Height = "camera"
    residual: ResidualKind = "none"
    artifact: str | None = None  # the shipped artifact's folder under checkpoints/ (None: nothing learned)
    artifact_kind: ArtifactKind | None = None
    trained_by: str | None = None  # the training method (`swingrl train --method`) that made its policy
    recipe: Recipe | None = None  # the curriculum schedule its policy was trained with
    continues: str | None = None  # its training starts from a finished policy of this method (stage 3)
    starts_from: str | None = None  # a seed sweep starts its runs from this method's stage-2 checkpoint
    seeds: bool = False  # more training seeds are published under checkpoints/seeds/<artifact>_s<seed>
    label: str = ""  # its name in a variant table of the report ("ours", "w/o WM")
    train_command: str | None = None  # how to make its artifact (what a report says where it is missing)

    def __post_init__(self):
        learned = self.estimator == "world-model" or self.residual != "none"
        if learned != (self.artifact is not None) or (self.artifact is None) != (self.artifact_kind is None):
            raise ValueError(f"method {self.name!r}: a learned part (world model or residual) needs an artifact and "
                             "its kind, and nothing else has one")
        if self.residual != "none" and self.artifact_kind != "policy":
            raise ValueError(f"method {self.name!r}: a residual comes from a policy artifact")
        if self.height == "kinematic" and self.estimator != "world-model":
            raise ValueError(f"method {self.name!r}: the kinematic height refines a world model's estimate")
        if (self.trained_by is None) != (self.recipe is None) or (self.trained_by is None) != (
                self.artifact_kind != "policy"):
            raise ValueError(f"method {self.name!r}: a policy artifact names the training method and recipe that "
                             "made it, and only a policy artifact does")

    @property
    def needs_checkpoint(self) -> bool:
        return self.artifact is not None

    @property
    def default_checkpoint(self) -> Path | None:
        return None if self.artifact is None else SHIPPED_CHECKPOINTS / self.artifact

    @property
    def envelope(self) -> DescentEnvelope | None:
        """The descent envelope its residual's descent command acts in (None: its residual commands no descent)."""
        return DescentEnvelope() if self.residual == "velocity+descent" else None

    @property
    def trainable(self) -> bool:
        """`swingrl train --method NAME` trains it (the others reuse a trained method's artifact)."""
        return self.trained_by == self.name


METHODS: dict[str, MethodSpec] = {}


def register(spec: MethodSpec) -> MethodSpec:
    """Add a method to the registry (its name must be new, its controller registered)."""
    if spec.name in METHODS:
        raise ValueError(f"method {spec.name!r} is already registered")
    if spec.controller not in CONTROLLERS:
        raise ValueError(f"method {spec.name!r}: unknown controller {spec.controller!r}; registered: "
                         f"{', '.join(CONTROLLERS)} (register_controller adds one)")
    METHODS[spec.name] = spec
    return spec


def register_controller(name: str, make: Callable[[EnvConfig], Controller]) -> None:
    """Add a controller (the ``agents.base.Controller`` protocol) that methods may name."""
    if name in CONTROLLERS:
        raise ValueError(f"controller {name!r} is already registered")
    CONTROLLERS[name] = make


def method_names() -> tuple[str, ...]:
    return tuple(METHODS)


def spec(name: str) -> MethodSpec:
    """The spec of a registered method (ValueError naming the valid ones otherwise)."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods are {', '.join(METHODS)}")
    return METHODS[name]


def trainable_methods() -> tuple[str, ...]:
    return tuple(name for name, s in METHODS.items() if s.trainable)


def make_agent(name: str, level: str | Level = "L0", checkpoint: str | Path | None = None,
               env_config: EnvConfig | None = None) -> Agent:
    """A fresh agent of method ``name`` for ``level`` and an env built with ``env_config`` (default: EnvConfig()).

    Learned methods need their ``checkpoint`` directory (default: the shipped one). Classical controllers are
    tuned once and identical on every level; the level is passed so that a method may pick level-dependent
    pieces."""
    method = spec(name)
    get_level(level)  # a wrong level name is an error here, for every method alike
    if method.needs_checkpoint and checkpoint is None:
        if not method.default_checkpoint.is_dir():
            raise ValueError(f"method {name!r} needs a checkpoint directory (the shipped one, "
                             f"{method.default_checkpoint}, is missing)")
        checkpoint = method.default_checkpoint
    if not method.needs_checkpoint and checkpoint is not None:
        raise ValueError(f"method {name!r} has no learned parts; it takes no checkpoint")
    env = env_config or EnvConfig()
    if method.artifact_kind is None:
        return assemble(env, controller=method.controller)
    if method.artifact_kind == "world-model":
        from swingrl.agents.world_model import load_step_model

        return assemble(env, world_model=load_step_model(checkpoint)[0], controller=method.controller,
                        kinematic_height=method.height == "kinematic", envelope=method.envelope)
    return _policy_agent(method, Path(checkpoint), env)


def reported_as(training: dict) -> tuple[str, ...]:
    """The method names under which a policy trained with this training config may be reported: a record's method
    name must say how its policy was trained (a --no-curriculum policy is never a "swingrl" row)."""
    trained_by = training.get("method")
    if trained_by not in METHODS:
        return ()
    recipe = METHODS[trained_by].recipe if METHODS[trained_by].continues or training.get("curriculum", True) \
        else "no-curriculum"
    return tuple(s.name for s in METHODS.values() if s.trained_by == trained_by and s.recipe == recipe)


def _policy_agent(method: MethodSpec, checkpoint: Path, env: EnvConfig) -> Agent:
    """The method's agent from a policy artifact: its world model or hold-last, its residual or none."""
    from swingrl.agents.residual import load_policy

    actor, world_model, art = load_policy(checkpoint)
    allowed = reported_as(art.config.get("training", {}))
    if method.name not in allowed:
        hint = f"; evaluate it with --methods {allowed[0]}" if allowed else ""
        raise ValueError(f"{checkpoint} holds a policy trained as {' / '.join(allowed) or 'no registered method'}, "
                         f"not {method.name}{hint}")
    if method.estimator == "world-model" and world_model is None:
        raise ValueError(f"{checkpoint} holds no world model, which {method.name} needs (a damaged artifact?)")
    if method.residual != "none" and actor.cfg.descent_command != (method.residual == "velocity+descent"):
        raise ValueError(f"{checkpoint} holds an actor {'with' if actor.cfg.descent_command else 'without'} a "
                         f"descent command, and {method.name}'s residual is {method.residual!r}")
    return assemble(env, world_model if method.estimator == "world-model" else None,
                    actor if method.residual != "none" else None, controller=method.controller,
                    kinematic_height=method.height == "kinematic", envelope=method.envelope)


def assemble(env: EnvConfig, world_model: OnlineModel | StepModel | None = None,
             actor: NumpyActor | Residual | None = None, prior: PriorConfig | None = None,
             kinematic_height: bool = False, controller: str = PRIOR,
             envelope: DescentEnvelope | None = None) -> Agent:
    """The ``controller`` for ``env`` (the anti-swing prior by default, its gains ``prior``, default the tuned
    ones), with the world model as its estimator (hold-last without one) and a residual (none without one):
    a = G(u_base + a_res). Every agent is built here, so every piece gets the env's control period; none of it
    needs torch.

    ``world_model``: a network training online (``OnlineModel``) or any ``StepModel`` with its step (NumPy, or
    ONNX Runtime in a deployment bundle); ``actor``: a deployed actor (``NumpyActor``: its squashed mean is the
    residual) or any ``Residual`` (e.g. the bundle's ONNX actor). ``swingrl-descent``'s pieces (beyond the paper),
    each a wrapper around the paper's: ``kinematic_height``, the estimate's height from the end effector's
    kinematics (``agents.height``); ``envelope``, the gate that obeys a descent command inside it
    (``agents.descent``)."""
    estimator = HoldLast()
    if kinematic_height and world_model is None:
        raise ValueError("the kinematic height refines a world model's estimate; give the world model too")
    if world_model is not None:
        from swingrl.agents.world_model import WorldModelEstimator

        estimator = WorldModelEstimator(world_model, control_dt=env.control_dt)
    if kinematic_height:
        estimator = KinematicHeightEstimator(estimator, env.control_dt)
    residual = actor
    if actor is not None and not hasattr(actor, "act"):  # a network, not a Residual yet
        from swingrl.agents.residual import ResidualPolicy

        residual = ResidualPolicy(actor)
    if prior is not None and controller != PRIOR:
        raise ValueError(f"prior gains are for the {PRIOR}, not the {controller} controller")
    made = AntiSwingPrior(prior, env=env) if prior is not None else CONTROLLERS[controller](env)
    if envelope is not None:
        made = EnvelopeController(made, envelope)
    return Agent(estimator, made, residual)


_PAPER_RETRAIN = "RETRAIN_POLICIES=1 scripts/reproduce.sh"
for _spec in (
    MethodSpec("pid", "hold-last estimator + PID on the payload position error", controller="pid"),
    MethodSpec("mpc", "hold-last estimator + MPC on the nominal pendulum model", controller="mpc"),
    MethodSpec("prior", "hold-last estimator + anti-swing prior, no residual"),
    MethodSpec("prior-wm", "world-model estimator (checkpoints/wm_l4, trained offline on prior rollouts) + anti-swing "
               "prior, no residual", estimator="world-model", artifact="wm_l4", artifact_kind="world-model",
               train_command="RETRAIN_WM=1 scripts/reproduce.sh"),
    MethodSpec("swingrl", "world model (trained online) + anti-swing prior + recurrent residual policy (the paper's "
               "method)", estimator="world-model", residual="velocity", artifact="swingrl", artifact_kind="policy",
               trained_by="swingrl", recipe="curriculum", seeds=True, label="ours",
               train_command=f"{_PAPER_RETRAIN} (or swingrl train --method swingrl --out runs/swingrl_s0)"),
    MethodSpec("swingrl-no-wm", "SwingRL's residual policy with hold-last instead of its world model (Table III(b) "
               "w/o WM)", residual="velocity", artifact="swingrl", artifact_kind="policy", trained_by="swingrl",
               recipe="curriculum", label="w/o WM",
               train_command=f"{_PAPER_RETRAIN} (it is SwingRL's policy with hold-last)"),
    MethodSpec("swingrl-no-residual", "SwingRL with its residual switched off: its own world model + the anti-swing "
               "prior (Table III(a) w/o residual)", estimator="world-model", artifact="swingrl",
               artifact_kind="policy", trained_by="swingrl", recipe="curriculum", label="w/o residual",
               train_command=f"{_PAPER_RETRAIN} (it is SwingRL's world model with the prior)"),
    MethodSpec("residual-rl", "hold-last + anti-swing prior + residual policy trained without a world model "
               "(baseline)", residual="velocity", artifact="residual_rl", artifact_kind="policy",
               trained_by="residual-rl", recipe="curriculum", seeds=True, starts_from="swingrl",
               train_command=_PAPER_RETRAIN),
    MethodSpec("swingrl-descent", "beyond the paper: SwingRL trained on through stage 3 (to L6 Storm) whose policy "
               "also commands the descent inside a safety envelope on the estimate's forecast, its height from the "
               "end effector's kinematics (`swingrl train --method swingrl-descent`)", estimator="world-model",
               height="kinematic", residual="velocity+descent", artifact="swingrl_descent", artifact_kind="policy",
               trained_by="swingrl-descent", recipe="descent", continues="swingrl",
               train_command="swingrl train --method swingrl-descent --out runs/swingrl_descent_s0 --validation-level "
                             "L6 && cp -r runs/swingrl_descent_s0/policy checkpoints/swingrl_descent"),
    MethodSpec("swingrl-no-curriculum", "SwingRL trained without the stage-1 curriculum (`swingrl train "
               "--no-curriculum`; Table III(a) w/o curriculum)", estimator="world-model", residual="velocity",
               artifact="swingrl_no_curriculum", artifact_kind="policy", trained_by="swingrl", recipe="no-curriculum",
               label="w/o curriculum",
               train_command="swingrl train --method swingrl --no-curriculum --out runs/swingrl_no_curriculum && "
                             "cp -r runs/swingrl_no_curriculum/policy checkpoints/swingrl_no_curriculum"),
):
    register(_spec)
