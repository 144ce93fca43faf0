"""`swingrl export`: a learned method as a deployment bundle, and the controller a bundle defines.

A bundle is a directory:

* ``actor.onnx`` (methods with a residual) and ``world_model.onnx`` (methods with the world-model estimator):
  the networks, described in their ONNX metadata (:mod:`swingrl.rig.onnx_export` writes them,
  :mod:`swingrl.rig.onnx_models` runs them);
* ``controller.json``: everything else the controller is made of — the method and its composition (estimator,
  controller, residual), the prior's gains and gate G, the end-effector limits and control period the gate was
  built for, the residual bound, the state / o_t / context layouts by entry name, the rig's
  :class:`SupervisorConfig` and :class:`RuntimeConfig`, where the networks came from (the source artifact's
  SHA-256), the versions of the packages that wrote it, and the manifest: the SHA-256 of every other file;
* ``signature.json`` (optional, :mod:`swingrl.rig.signing`): an Ed25519 signature over the SHA-256 of every other
  file, ``controller.json`` included.

:func:`load_bundle` checks the format, the keys and the manifest before anything runs, and refuses a damaged,
incomplete or foreign bundle with one line (:class:`BundleError`). Every file is read once (a symlink, or
anything but a regular file, is refused: it could point out of the bundle), and what is hashed, verified and
loaded are those bytes; :attr:`Bundle.digests` holds their SHA-256 for the rig's log. Given a trusted key, the
signature is checked before anything is parsed. ``controller.json`` is the file a rig edits (its supervisor
limits, say); its fields are validated by the configs they rebuild, and the supervisor's speed and acceleration
limits may only tighten the actuation limits the gate was built for. :meth:`Bundle.make_agent` is
the controller: the networks on ONNX Runtime, the prior and G in NumPy, as an :class:`Agent` with the API of
``make_agent``'s, so the rig runtime and the evaluation run either.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import stat
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Annotated

import tyro

from swingrl import artifacts, spaces, versions
from swingrl.agents.base import Agent
from swingrl.agents.methods import METHODS, PRIOR, assemble, make_agent
from swingrl.agents.descent import DescentEnvelope
from swingrl.agents.prior import GateConfig, PriorConfig
from swingrl.options import MaybePath
from swingrl.rig import signing
from swingrl.rig.config import RuntimeConfig, SupervisorConfig
from swingrl.rig.signing import SIGNATURE_FILE
from swingrl.sim.config import ActuationLimits, EnvConfig

FORMAT = "swingrl-bundle"
VERSION = 2  # 2: the descent envelope is its own entry, beside the gate
CONTROLLER_FILE = "controller.json"
ACTOR_FILE = "actor.onnx"
WORLD_MODEL_FILE = "world_model.onnx"
MODEL_FILES = {"actor": ACTOR_FILE, "world_model": WORLD_MODEL_FILE}
ESTIMATORS = ("world-model", "hold-last")
HEIGHTS = ("camera", "kinematic")  # where ŝ_t's height comes from (kinematic: agents.height, swingrl-descent)
CONTROLLER = PRIOR  # the controller every exportable method composes with
KEYS = ("format", "version", "method", "composition", "models", "prior", "gate", "envelope", "limits",
        "residual_bound",
        "window", "layout", "supervisor", "runtime", "source", "versions", "manifest")  # what load_bundle requires
EXPORTABLE = tuple(name for name, s in METHODS.items() if s.needs_checkpoint and s.controller == CONTROLLER)


class BundleError(ValueError):
    """A bundle that is damaged, incomplete or not a bundle of this version."""


@dataclass(frozen=True)
class ExportConfig:
    """Which learned method to export, from which artifact, into which directory."""

    out: Path
    """The bundle directory: new, empty, or an earlier bundle (replaced)."""
    method: Annotated[str, tyro.conf.arg(help=f"The learned method to export; one of: {', '.join(EXPORTABLE)}.")] = (
        "swingrl")
    checkpoint: MaybePath = None
    """The method's artifact directory; default: its shipped one (checkpoints/)."""
    sign: MaybePath = None
    """Sign the bundle with this Ed25519 private key in PEM (`swingrl rig keygen`), writing signature.json, so
    that `swingrl rig serve --trust` runs it only as written."""


# ---------------------------------------------------------------------------------------------- export
def export(method: str, out: str | Path, checkpoint: str | Path | None = None, sign=None) -> Path:
    """Write the bundle of ``method`` (its ``checkpoint``, default the shipped one) into ``out``; returns ``out``.
    ``sign``: an Ed25519 private key (:func:`swingrl.rig.signing.load_private_key`) to sign it with.

    The composition is the method's spec (``agents.methods.MethodSpec``); ``make_agent`` refuses an artifact
    trained as another method, and the bundle holds the networks of the agent it assembles."""
    from swingrl.rig import onnx_export  # torch and onnx: exporting is a training-side job (the [train] extra)
    from swingrl.rl.actor import load_trained_policy
    from swingrl.rl.world_model_network import load_artifact

    if method not in METHODS:
        raise BundleError(f"unknown method {method!r}; exportable methods are {', '.join(EXPORTABLE)}")
    if method not in EXPORTABLE:
        raise BundleError(f"method {method!r} has no learned parts, so there is no policy to export; exportable "
                          f"methods are {', '.join(EXPORTABLE)}")
    out = Path(out)
    existing = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    foreign = [name for name in existing if name not in (CONTROLLER_FILE, SIGNATURE_FILE, *MODEL_FILES.values())]
    if foreign:
        raise BundleError(f"--out {out} holds files that are not a bundle's ({', '.join(foreign[:3])}"
                          f"{', …' if len(foreign) > 3 else ''}); export into a new or empty directory, or over an "
                          "earlier bundle")
    spec = METHODS[method]
    source = Path(checkpoint) if checkpoint is not None else spec.default_checkpoint
    agent = make_agent(method, checkpoint=source)
    index = artifacts.read_json(source / artifacts.INDEX_FILE)
    trained = load_trained_policy(source) if spec.artifact_kind == "policy" else (None, load_artifact(source)[0])
    world_model = trained[1] if spec.estimator == "world-model" else None  # the torch networks the agent runs
    actor = trained[0] if spec.residual != "none" else None
    env = agent.controller.env_config

    origin = {"checkpoint": str(source), "kind": index.get("kind"),
              "artifact_sha256": artifacts.sha256(source / artifacts.INDEX_FILE),
              "weights": {name: entry.get("sha256") for name, entry in index.get("weights", {}).items()}}
    metadata = {"method": method, "control_dt": env.control_dt, "source_artifact": str(source),
                "source_sha256": origin["artifact_sha256"], "source_weights_sha256": origin["weights"],
                "swingrl_version": versions.package_version("swingrl")}
    if actor is not None:
        metadata["residual_bound"] = list(actor.cfg.residual_bound)

    out.mkdir(parents=True, exist_ok=True)
    for name in (CONTROLLER_FILE, SIGNATURE_FILE, *MODEL_FILES.values()):  # an old bundle: gone until the index
        (out / name).unlink(missing_ok=True)
    models = {}
    if world_model is not None:
        models["world_model"] = onnx_export.export_world_model(world_model, out / WORLD_MODEL_FILE, metadata).name
    if actor is not None:
        models["actor"] = onnx_export.export_actor(actor, out / ACTOR_FILE, metadata).name

    prior = agent.controller.config
    controller = {
        "format": FORMAT, "version": VERSION, "method": method, "description": spec.description,
        "composition": {"estimator": spec.estimator, "height": spec.height, "controller": spec.controller,
                        "residual": spec.residual != "none"},
        "models": models,
        "prior": {f.name: getattr(prior, f.name) for f in fields(prior) if f.name != "gate"},
        "gate": asdict(prior.gate),
        "envelope": None if spec.envelope is None else asdict(agent.controller.envelope),
        "limits": asdict(env.limits),
        "residual_bound": None if actor is None else list(actor.cfg.residual_bound),
        "window": None if actor is None else actor.cfg.window,
        "layout": {"state": list(spaces.STATE_NAMES), "observation": list(spaces.OBS_NAMES),
                   "context": list(spaces.CONTEXT_NAMES), "proprio": list(spaces.PROPRIO_NAMES)},
        "supervisor": SupervisorConfig().to_dict(),
        "runtime": RuntimeConfig(control_dt=env.control_dt).to_dict(),
        "source": origin,
        "versions": {"swingrl": versions.package_version("swingrl"), **versions.environment(),
                     **{p: versions.package_version(p) for p in ("onnx", "onnxruntime")}},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "git_commit": artifacts.git_commit(),
        "manifest": {name: artifacts.sha256(out / name) for name in models.values()},
    }
    (out / CONTROLLER_FILE).write_text(json.dumps(controller, indent=2) + "\n")  # then it is a bundle
    if sign is not None:
        signing.write_signature(out, sign, _digests(_read_files(out)))
    return out


def main(cfg: ExportConfig) -> int:
    key = signing.load_private_key(cfg.sign) if cfg.sign is not None else None  # a bad key: before any work
    out = export(cfg.method, cfg.out, cfg.checkpoint, sign=key)
    # what a rig will do first: it must accept what was written (and, signed, only with this key)
    bundle = load_bundle(out, trust=None if key is None else key.public_key())
    sizes = ", ".join(f"{name} {(out / name).stat().st_size / 1024:.0f} KiB" for name in bundle.digests)
    print(f"wrote the {bundle.method} bundle to {out}: {sizes}")
    print(f"SHA-256: {bundle.digest_summary()}")
    return 0


# ---------------------------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class Bundle:
    """A loaded, checked bundle. ONNX Runtime sessions are made once here and shared by the agents it makes (a
    session is stateless; each agent keeps its own window and rollout)."""

    directory: Path
    method: str
    controller: dict  # controller.json as read
    supervisor: SupervisorConfig
    runtime: RuntimeConfig
    prior: PriorConfig
    envelope: DescentEnvelope | None  # where the actor's descent command acts (swingrl-descent), None: it has none
    limits: ActuationLimits
    sessions: dict  # model name ("actor", "world_model") -> onnxruntime.InferenceSession
    digests: dict[str, str] = field(default_factory=dict)  # file name -> SHA-256 (hex) of every file, as loaded
    signed_by: str | None = None  # the trusted key's fingerprint, when the signature was checked

    def digest_summary(self) -> str:
        """One line for a lab log: the SHA-256 of controller.json, then of every other file, and the key."""
        names = sorted(self.digests, key=lambda name: (name != CONTROLLER_FILE, name))
        line = ", ".join(f"{name} {self.digests[name]}" for name in names)
        return line + (f"; signed by the trusted key {self.signed_by}" if self.signed_by else "")

    @property
    def env_config(self) -> EnvConfig:
        """The env the controller was built for: its control period and end-effector limits."""
        return EnvConfig(control_dt=self.runtime.control_dt, limits=self.limits)

    def make_agent(self) -> Agent:
        """A fresh controller: estimator (world model on ONNX Runtime, or hold-last) + prior + residual, put
        together by the method table's one assembly (``swingrl.agents.methods.assemble``)."""
        from swingrl.rig.onnx_models import OnnxResidual, OnnxWorldModel

        world_model = OnnxWorldModel(self.sessions["world_model"]) if "world_model" in self.sessions else None
        residual = OnnxResidual(self.sessions["actor"]) if "actor" in self.sessions else None
        return assemble(self.env_config, world_model, residual, prior=self.prior,
                        kinematic_height=self.controller["composition"].get("height") == "kinematic",
                        envelope=self.envelope)


def load_bundle(directory: str | Path, trust=None) -> Bundle:
    """The bundle in ``directory``, checked: no symlink and nothing but regular files, format and version, every
    key, every file against the manifest, the configs it rebuilds, the supervisor within the actuation limits,
    and the networks' metadata against controller.json. ``trust``: an Ed25519 public key (a PEM file, or the key)
    whose signature over exactly the bundle's current files is required. Anything else: :class:`BundleError`."""
    path = Path(directory)
    index = path / CONTROLLER_FILE
    if not path.is_dir():
        raise BundleError(f"bundle {path} is not a directory")
    if not (index.is_file() or index.is_symlink()):
        raise BundleError(f"{path} holds no {CONTROLLER_FILE}: not a bundle (write one with `swingrl export`)")
    key = None
    if trust is not None:
        try:
            key = signing.load_public_key(trust) if isinstance(trust, (str, Path)) else trust
        except ValueError as err:
            raise BundleError(str(err)) from None
    files = _read_files(path)
    digests = _digests(files)
    if key is not None:
        try:
            signing.verify(str(path), files.get(SIGNATURE_FILE), digests, key)
        except ValueError as err:
            raise BundleError(str(err)) from None
    try:
        data = json.loads(files[CONTROLLER_FILE].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BundleError(f"{index} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise BundleError(f"{index} must hold a JSON object")
    if data.get("format") != FORMAT or data.get("version") != VERSION:
        raise BundleError(f"{index} is format {data.get('format')!r} version {data.get('version')!r}; this swingrl "
                          f"reads {FORMAT} version {VERSION} (export it again with `swingrl export`)")
    missing = [k for k in KEYS if k not in data]
    if missing:
        raise BundleError(f"{index} lacks {', '.join(missing)}: an incomplete bundle")
    _check_manifest(path, data, digests)
    try:
        composition, models = dict(data["composition"]), dict(data["models"])
        supervisor = SupervisorConfig.from_dict(data["supervisor"])
        runtime = RuntimeConfig.from_dict(data["runtime"])
        prior = PriorConfig(**data["prior"], gate=GateConfig(**data["gate"]))
        envelope = None if data["envelope"] is None else DescentEnvelope(**data["envelope"])
        limits = ActuationLimits(**data["limits"])
    except (TypeError, ValueError) as err:
        raise BundleError(f"{index}: {err}") from None
    _check_supervisor(index, supervisor, limits)
    estimator, residual = composition.get("estimator"), composition.get("residual")
    if estimator not in ESTIMATORS or composition.get("controller") != CONTROLLER or not isinstance(residual, bool):
        raise BundleError(f"{index}: unknown composition {composition}; this swingrl composes an estimator "
                          f"({' or '.join(ESTIMATORS)}) with the {CONTROLLER} and an optional residual")
    if composition.get("height", "camera") not in HEIGHTS or (
            composition.get("height") == "kinematic" and estimator != "world-model"):
        raise BundleError(f"{index}: unknown composition {composition}; the height is one of {' or '.join(HEIGHTS)}, "
                          "and a kinematic height refines a world model's estimate")
    wanted = {"world_model": estimator == "world-model", "actor": residual}
    if set(models) != {name for name, needed in wanted.items() if needed} or any(
            models[name] != MODEL_FILES[name] for name in models):
        raise BundleError(f"{index}: models {models} do not fit the composition {composition}")
    sessions = _sessions(path, models, runtime, data, files)
    from swingrl.rig.onnx_models import actor_descent_command, session_metadata

    descent = "actor" in sessions and actor_descent_command(session_metadata(sessions["actor"]))
    if descent != (envelope is not None):
        raise BundleError(f"{index}: " + ("its actor outputs a descent command, but there is no envelope for it"
                                          if descent else "an envelope without an actor that outputs a descent command"))
    return Bundle(path, str(data["method"]), data, supervisor, runtime, prior, envelope, limits, sessions, digests,
                  None if key is None else signing.fingerprint(key))


def _shown(name: str) -> str:
    return name if name.isprintable() else repr(name)


def _read_files(path: Path) -> dict[str, bytes]:
    """Every file of the bundle directory ``path`` (name -> bytes), each opened once without following links.
    A symlink could lead out of the bundle, and a FIFO or device would block or never end: both are refused, as
    is a subdirectory (a bundle is a flat directory of files)."""
    root = path.resolve()
    files = {}
    for entry in sorted(path.iterdir()):
        shown = path / _shown(entry.name)
        if entry.is_symlink():
            raise BundleError(f"{shown} is a symlink (to {_shown(os.readlink(entry))}): a bundle holds its own "
                              "files, not links")
        if entry.resolve().parent != root:
            raise BundleError(f"{shown} resolves to {_shown(str(entry.resolve()))}, outside the bundle {root}")
        try:
            fd = os.open(entry, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
        except OSError as err:
            raise BundleError(f"{shown} cannot be read: {err.strerror}") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise BundleError(f"{shown} is not a regular file: a bundle is a flat directory of files")
        with os.fdopen(fd, "rb") as f:
            files[entry.name] = f.read()
    return files


def _digests(files: dict[str, bytes]) -> dict[str, str]:
    return {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}


def _check_manifest(path: Path, data: dict, digests: dict[str, str]) -> None:
    manifest = data["manifest"]
    if not isinstance(manifest, dict) or not isinstance(data["models"], dict) or not all(
            isinstance(name, str) for name in data["models"].values()):
        raise BundleError(f"{path / CONTROLLER_FILE}: manifest and models must be JSON objects (models: of file "
                          "names)")
    unlisted = sorted(set(data["models"].values()) - set(manifest))
    if unlisted:
        raise BundleError(f"{path / CONTROLLER_FILE}: the manifest does not list {', '.join(unlisted)}")
    root = path.resolve()
    for name, digest in manifest.items():
        file = path / str(name)
        if (str(name) in ("", ".", "..", CONTROLLER_FILE, SIGNATURE_FILE) or file.parent != path
                or file.is_symlink() or file.resolve().parent != root):
            raise BundleError(f"{path / CONTROLLER_FILE}: manifest entry {name!r} is not a file of the bundle")
        if str(name) not in digests:
            raise BundleError(f"{file} is missing: an incomplete bundle")
        if digests[str(name)] != digest:
            raise BundleError(f"{file} does not match its SHA-256 in the manifest: the file is damaged or was "
                              "replaced")


_BOUNDS = {"max_speed": ("max_speed_xy", "max_speed_xy", "max_speed_z", "m/s"),
           "max_accel": ("max_accel_xy", "max_accel_xy", "max_accel_z", "m/s²")}  # supervisor -> ActuationLimits


def _check_supervisor(index: Path, supervisor: SupervisorConfig, limits: ActuationLimits) -> None:
    """The supervisor may tighten the actuation limits the gate and the policy were built for, never widen them:
    a command the gate would never send, let through, is a command no trial has tested."""
    for setting, (*bounds, unit) in _BOUNDS.items():
        for axis, value, bound_name in zip("xyz", getattr(supervisor, setting), bounds):
            bound = getattr(limits, bound_name)
            if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not (
                    math.isfinite(bound) and bound > 0):
                raise BundleError(f"{index}: limits {bound_name} must be a positive finite number, got {bound!r}")
            if not value <= bound:
                raise BundleError(f"{index}: supervisor {setting} {axis} is {value} {unit}, above the bundle's "
                                  f"actuation limit {bound_name} {bound} {unit} the gate was built for")


_METADATA = {"actor": ("model", "method", "control_dt", "window", "residual_bound", "outputs"),
             "world_model": ("model", "method", "control_dt", "hidden_size")}  # what the runtime reads


def _sessions(path: Path, models: dict, runtime: RuntimeConfig, data: dict, files: dict[str, bytes]) -> dict:
    """ONNX Runtime sessions of the networks (from the bytes that were hashed), after their metadata agreed with
    controller.json."""
    from onnxruntime.capi.onnxruntime_pybind11_state import Fail, InvalidGraph, InvalidProtobuf

    from swingrl.rig.onnx_models import actor_descent_command, session, session_metadata

    sessions = {}
    for name, file in models.items():
        try:
            sess = session(files[file])
            meta = session_metadata(sess)
        except (Fail, InvalidGraph, InvalidProtobuf, json.JSONDecodeError) as err:
            raise BundleError(f"{path / file} is not a readable ONNX model: {str(err).splitlines()[0]}") from None
        lacking = [k for k in _METADATA[name] if k not in meta]
        if lacking:
            raise BundleError(f"{path / file} lacks the metadata {', '.join(lacking)}: not a bundle's network")
        if name == "actor":
            try:
                actor_descent_command(meta)
            except ValueError as err:
                raise BundleError(f"{path / file}: {err}") from None
        if meta["model"] != name or meta["method"] != data["method"]:
            raise BundleError(f"{path / file} holds the {meta.get('model')!r} of {meta.get('method')!r}, not the "
                              f"{name!r} of {data['method']!r}")
        if abs(float(meta["control_dt"]) - runtime.control_dt) > 1e-12:
            raise BundleError(f"{path / file} was trained for a control period of {meta['control_dt']} s, but "
                              f"runtime.control_dt is {runtime.control_dt} s")
        if name == "actor" and meta["residual_bound"] != data["residual_bound"]:
            raise BundleError(f"{path / file} bounds the residual by {meta['residual_bound']} m/s, but "
                              f"{CONTROLLER_FILE} says {data['residual_bound']}")
        sessions[name] = sess
    return sessions


# ---------------------------------------------------------------------------------------------- evaluation
def agent_factory(directory: str | Path):
    """An ``eval.backends.AgentFactory`` playing the bundle in ``directory`` (loaded once per process, so a
    spawned worker loads it itself); the method name asked for must be the bundle's."""
    return functools.partial(_bundle_agent, str(Path(directory).resolve()))


@functools.lru_cache(maxsize=4)
def _loaded(directory: str) -> Bundle:
    return load_bundle(directory)


def _bundle_agent(directory: str, method: str, level) -> Agent:
    bundle = _loaded(directory)
    if method != bundle.method:
        raise ValueError(f"the bundle {directory} holds {bundle.method!r}, not {method!r}")
    return bundle.make_agent()


# ---------------------------------------------------------------------------------------------- signing
@dataclass(frozen=True)
class SignConfig:
    """Which bundle to sign (again) with which key."""

    bundle: Path
    """The bundle directory (`swingrl export --out DIR`); it must load (`load_bundle`) before it is signed."""
    key: Path
    """The Ed25519 private key in PEM (`swingrl rig keygen`)."""


def sign_main(cfg: SignConfig) -> int:
    """`swingrl rig sign`: sign a bundle that loads (again, after an edit of controller.json)."""
    key = signing.load_private_key(cfg.key)
    bundle = load_bundle(cfg.bundle)  # never sign a bundle that would be refused anyway
    signing.write_signature(cfg.bundle, key, bundle.digests)
    load_bundle(cfg.bundle, trust=key.public_key())
    print(f"signed the {bundle.method} bundle {cfg.bundle} with key {signing.fingerprint(key.public_key())}")
    return 0
