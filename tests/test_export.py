"""`swingrl export` and the bundles it writes: the ONNX networks compute what the deployed NumPy twins compute, a
bundle's agent plays the shipped agent's episodes, and a damaged or incomplete bundle is refused in one line."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from swingrl import artifacts, cli, spaces
from swingrl.agents.methods import METHODS, make_agent
from swingrl.agents.descent import DescentEnvelope, EnvelopeController
from swingrl.agents.height import KinematicHeightEstimator
from swingrl.agents.world_model import WorldModelEstimator
from swingrl.episodes import TUNING
from swingrl.rig import bundle as bundles
from swingrl.rig.bundle import BundleError, load_bundle
from swingrl.rig.config import RuntimeConfig, SupervisorConfig
from swingrl.rig.onnx_export import read_metadata
from swingrl.rig.onnx_models import WM_INPUTS, OnnxWorldModel, session
from swingrl.rl.actor import load_trained_policy
from swingrl.rollout import play
from swingrl.sim.env import HoistEnv

METHODS_EXPORTED = {  # method -> (estimator, residual), as DESIGN.md's method table composes them
    "swingrl": ("world-model", True), "prior-wm": ("world-model", False),
    "swingrl-no-wm": ("hold-last", True), "residual-rl": ("hold-last", True),
    "swingrl-descent": ("world-model", True)}  # beyond the paper: its actor adds the descent command
EPISODE = TUNING.start  # a tuning episode: never a benchmark one for a check that is not a result


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The four bundles, written through the command line."""
    root = tmp_path_factory.mktemp("bundles")
    for method in METHODS_EXPORTED:
        assert cli.main(["export", "--method", method, "--out", str(root / method)]) == 0
    return root


@pytest.fixture(scope="module")
def env():
    return HoistEnv("L4")


def _one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert message and "\n" not in message, message
    return message


# ---------------------------------------------------------------------------------------------- what is written
@pytest.mark.parametrize("method", METHODS_EXPORTED)
def test_every_learned_method_writes_a_loadable_bundle(exported, method):
    b = load_bundle(exported / method)
    estimator, residual = METHODS_EXPORTED[method]
    c = b.controller
    height = "kinematic" if method == "swingrl-descent" else "camera"
    assert b.method == method and c["composition"] == {"estimator": estimator, "height": height,
                                                        "controller": "anti-swing-prior", "residual": residual}
    expected = {name for name, present in (("world_model.onnx", estimator == "world-model"),
                                           ("actor.onnx", residual)) if present}
    assert set(c["manifest"]) == expected == {p.name for p in (exported / method).iterdir()} - {"controller.json"}
    assert b.supervisor == SupervisorConfig() and b.runtime == RuntimeConfig()
    assert c["layout"]["observation"] == list(spaces.OBS_NAMES) and c["versions"]["onnxruntime"]
    agent = b.make_agent()
    assert isinstance(agent.estimator, KinematicHeightEstimator) == (height == "kinematic")
    inner = agent.estimator.inner if height == "kinematic" else agent.estimator
    assert isinstance(inner, WorldModelEstimator) == (estimator == "world-model")
    assert (agent.residual is not None) == residual
    assert isinstance(agent.controller, EnvelopeController) == (method == "swingrl-descent")


def test_onnx_metadata_names_inputs_period_bounds_and_source(exported):
    source = METHODS["swingrl"].default_checkpoint
    artifact_sha = artifacts.sha256(source / artifacts.INDEX_FILE)
    actor = read_metadata(exported / "swingrl" / "actor.onnx")
    world_model = read_metadata(exported / "swingrl" / "world_model.onnx")
    for meta in (actor, world_model):
        assert meta["method"] == "swingrl" and meta["control_dt"] == 0.1 and meta["source_sha256"] == artifact_sha
        assert meta["residual_bound"] == [0.1, 0.1, 0.03]
    assert actor["inputs"]["observations"]["entries"] == list(spaces.OBS_NAMES) and actor["window"] == 8
    inputs = world_model["inputs"]
    assert inputs["state"]["entries"] == list(spaces.STATE_NAMES)
    assert inputs["next_proprio"]["entries"] == list(spaces.PROPRIO_NAMES) == list(spaces.STATE_NAMES[10:15])
    assert inputs["context"]["entries"] == list(spaces.CONTEXT_NAMES)
    assert len(inputs["h"]["entries"]) == world_model["hidden_size"] == 96
    graph_inputs = [i.name for i in onnx.load(str(exported / "swingrl" / "world_model.onnx")).graph.input]
    assert graph_inputs == list(inputs)  # every input of the graph is described, in order
    prior_wm = read_metadata(exported / "prior-wm" / "world_model.onnx")  # its own artifact, without a residual
    assert prior_wm["source_sha256"] == artifacts.sha256(METHODS["prior-wm"].default_checkpoint / artifacts.INDEX_FILE)
    assert "residual_bound" not in prior_wm
    # the names are placed by the slices
    assert spaces.OBS_NAMES[spaces.OBS_CONTEXT] == spaces.CONTEXT_NAMES and len(set(spaces.OBS_NAMES)) == 25
    assert spaces.STATE_NAMES[spaces.HEIGHT_ERROR.start] == "height_error"


def test_the_descent_commands_bundle_names_its_fourth_output_and_the_envelope(exported, tmp_path):
    actor = read_metadata(exported / "swingrl-descent" / "actor.onnx")
    output = actor["outputs"]["residual"]
    assert output["shape"] == ["batch", 4] and output["entries"][-1] == "descent_command"
    assert read_metadata(exported / "swingrl" / "actor.onnx")["outputs"]["residual"]["shape"] == ["batch", 3]
    b = load_bundle(exported / "swingrl-descent")
    assert b.controller["envelope"] == dataclasses.asdict(DescentEnvelope()) and b.envelope == DescentEnvelope()
    assert b.controller["composition"]["height"] == "kinematic"
    assert load_bundle(exported / "swingrl").envelope is None and b.make_agent().controller.envelope == b.envelope
    # a descent command with no envelope to act in is refused, not obeyed by the paper's gate
    bare = tmp_path / "bare"
    shutil.copytree(exported / "swingrl-descent", bare)
    index = json.loads((bare / "controller.json").read_text())
    (bare / "controller.json").write_text(json.dumps({**index, "envelope": None}))
    with pytest.raises(BundleError, match="outputs a descent command, but there is no envelope"):
        load_bundle(bare)


# ---------------------------------------------------------------------------------------------- the same numbers
class RecordingStep:
    """A StepModel that records every step's inputs and outputs of the NumPy world model it wraps."""

    def __init__(self, net):
        self.net, self.calls, self.control_dt = net, [], net.control_dt

    def initial_recurrent_state(self):
        return self.net.initial_recurrent_state()

    def step(self, *args):
        out = self.net.step(*args)
        self.calls.append((args, out))
        return out


def test_onnx_networks_match_the_numpy_twins_on_recorded_inputs(exported, env):
    """40 steps of the shipped agent: every actor window and world-model step it computed, again on ONNX
    Runtime, one by one and as one batch."""
    agent = make_agent("swingrl", "L4")
    recorder = RecordingStep(agent.estimator.model)  # the NumPy step model the agent runs
    model = load_trained_policy(METHODS["swingrl"].default_checkpoint)[1]  # the torch network: log σ
    agent.estimator = WorldModelEstimator(recorder, control_dt=0.1)
    log = play(env, agent, EPISODE, 0, max_steps=40)
    assert len(recorder.calls) >= log.length - 1  # a step per control step after the first, more after losses

    observations = np.array([s.actor_observation for s in log.agent_steps])
    windows = np.array([observations[np.maximum(np.arange(t - 7, t + 1), 0)] for t in range(len(observations))])
    actor = session(exported / "swingrl" / "actor.onnx")
    residuals = np.array([s.residual.as_array() for s in log.agent_steps])
    one_by_one = np.array([actor.run(None, {"observations": w[None]})[0][0] for w in windows])
    batched = actor.run(None, {"observations": windows})[0]
    actor_diff = max(np.abs(one_by_one - residuals).max(), np.abs(batched - residuals).max())

    onnx_wm = OnnxWorldModel(session(exported / "swingrl" / "world_model.onnx"))
    wm_diff = 0.0
    for args, (state, (h, c)) in recorder.calls:
        got, (gh, gc) = onnx_wm.step(*args)
        wm_diff = max(wm_diff, np.abs(got - state).max(), np.abs(gh - h).max(), np.abs(gc - c).max())
    stacked = [np.stack([call[0][j] for call in recorder.calls]) for j in range(6)]
    h0, c0 = (np.stack([call[0][6][k] for call in recorder.calls]) for k in (0, 1))
    got, (gh, gc) = onnx_wm.step(*stacked, (h0, c0))
    want = np.stack([call[1][0] for call in recorder.calls]), np.stack([call[1][1][0] for call in recorder.calls])
    wm_diff = max(wm_diff, np.abs(got - want[0]).max(), np.abs(gh - want[1]).max())
    feed = dict(zip(WM_INPUTS, (*stacked[:4], stacked[4].astype(np.int64), stacked[5], h0, c0)))
    log_sigma = onnx_wm.session.run(["log_sigma"], feed)[0]
    as_float32 = {n: torch.as_tensor(v, dtype=torch.float32 if v.dtype == np.float64 else None)
                  for n, v in feed.items()}
    with torch.no_grad():  # log σ is no NumPy twin's output: compare with the training module (float32)
        torch_log_sigma = model(*(as_float32[n] for n in WM_INPUTS[:6]), (as_float32["h"], as_float32["c"]))[1]
    sigma_diff = np.abs(log_sigma - torch_log_sigma.numpy()).max()
    print(f"max |ONNX - NumPy|: actor {actor_diff:.1e} m/s, world-model step {wm_diff:.1e} "
          f"({len(recorder.calls)} steps); log σ vs torch {sigma_diff:.1e}")
    assert actor_diff < 1e-10 and wm_diff < 1e-10  # float64 graphs: rounding, not float32's 1e-7
    assert sigma_diff < 1e-5  # float32 against float64


@pytest.mark.parametrize("method", METHODS_EXPORTED)
def test_bundle_agent_plays_the_shipped_agents_episode(exported, env, method):
    """A full L4 episode: the same commands at every step. They agree to rounding (1e-17) at first; the swing's
    chaos amplifies that by about an order of magnitude every few steps (1e-6 m/s after 60 steps)."""
    shipped = play(env, make_agent(method, "L4"), EPISODE, 0)
    exported_log = play(env, load_bundle(exported / method).make_agent(), EPISODE, 0)
    assert exported_log.length == shipped.length and exported_log.outcome == shipped.outcome
    diff = np.abs(np.array(exported_log.actions) - np.array(shipped.actions)).max(axis=1)
    print(f"{method}: max |Δ command| {diff.max():.1e} m/s over {len(diff)} steps, {diff[:10].max():.1e} "
          "in the first 10")
    assert diff[:10].max() < 1e-12 and diff.max() < 1e-4


@pytest.mark.slow
def test_exported_controller_seats_the_shipped_agents_benchmark_episodes(exported, env):
    """64 benchmark episodes of L4 played by the bundle, through the evaluation's agent-factory interface, seat
    strictly where the committed records of the shipped agent (docs/results/learned) do, up to 2 flips. In this
    process: for 64 short episodes two spawned workers spend longer importing than they save."""
    from swingrl.eval.backends import run_episode
    from swingrl.eval.metrics import load_records
    from swingrl.levels import get_level

    committed = load_records(Path(__file__).resolve().parents[1] / "docs" / "results" / "learned" / "episodes.jsonl")
    factory, level = bundles.agent_factory(exported / "swingrl"), get_level("L4")
    played = {e: run_episode(env, factory("swingrl", level), "swingrl", e, 0)[0] for e in range(64)}
    reference = {e: committed[("swingrl", "L4", 0, e)] for e in range(64)}
    flips = [e for e in range(64) if played[e].success_strict != reference[e].success_strict]
    same_length = sum(played[e].steps == reference[e].steps for e in range(64))
    seated = sum(r.success_strict for r in played.values()), sum(r.success_strict for r in reference.values())
    print(f"flips {flips} of 64; same episode length in {same_length}; seated {seated[0]} (committed {seated[1]})")
    assert len(flips) <= 2


# ---------------------------------------------------------------------------------------------- refusals
@pytest.fixture
def copy_of(exported, tmp_path):
    def copy(method: str):
        target = tmp_path / method
        shutil.copytree(exported / method, target)
        return target
    return copy


def test_a_tampered_network_is_refused(copy_of):
    b = copy_of("swingrl")
    data = bytearray((b / "actor.onnx").read_bytes())
    data[len(data) // 2] ^= 1
    (b / "actor.onnx").write_bytes(bytes(data))
    with pytest.raises(BundleError) as err:
        load_bundle(b)
    assert "actor.onnx does not match its SHA-256 in the manifest" in _one_line(err)


def test_a_missing_network_is_refused(copy_of):
    b = copy_of("prior-wm")
    (b / "world_model.onnx").unlink()
    with pytest.raises(BundleError) as err:
        load_bundle(b)
    assert "world_model.onnx is missing" in _one_line(err)


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.pop("supervisor"), "lacks supervisor"),
    (lambda c: c.update(version=1), "version 1; this swingrl reads swingrl-bundle version 2 (export it again"),
    (lambda c: c.update(format="something-else"), "format 'something-else'"),
    (lambda c: c["manifest"].pop("actor.onnx"), "the manifest does not list actor.onnx"),
    (lambda c: c["runtime"].update(control_dt=0.05, command_lifetime=0.15),
     "control period of 0.1 s, but runtime.control_dt is 0.05"),
    (lambda c: c["supervisor"].update(hold_after=5.0), "need 0 < hold_after < stop_after"),
    (lambda c: c["prior"].update(k_x=1.0), "k_x"),
    (lambda c: c["composition"].update(residual=False), "do not fit the composition"),
    (lambda c: c["composition"].update(height="sonar"), "the height is one of camera or kinematic"),
    (lambda c: c["composition"].update(height="kinematic"), "a kinematic height refines a world model"),
])
def test_an_incomplete_or_foreign_controller_json_is_refused(copy_of, edit, message):
    b = copy_of("swingrl-no-wm")
    controller = json.loads((b / "controller.json").read_text())
    edit(controller)
    (b / "controller.json").write_text(json.dumps(controller))
    with pytest.raises(BundleError) as err:
        load_bundle(b)
    assert message in _one_line(err)


def test_a_directory_without_a_bundle_is_refused(tmp_path):
    with pytest.raises(BundleError) as err:
        load_bundle(tmp_path)
    assert "holds no controller.json" in _one_line(err)


def test_export_refuses_methods_without_a_policy_and_mismatched_artifacts(tmp_path, capsys):
    assert cli.main(["export", "--method", "pid", "--out", str(tmp_path / "pid")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "method 'pid' has no learned parts, so there is no policy to export" in err[0]
    residual_rl = METHODS["residual-rl"].default_checkpoint
    assert cli.main(["export", "--method", "swingrl", "--checkpoint", str(residual_rl), "--out",
                     str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not swingrl" in err[0]
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    assert cli.main(["export", "--method", "residual-rl", "--out", str(tmp_path / "taken")]) == 2
    assert "holds files that are not a bundle's (notes.txt)" in capsys.readouterr().err
    assert (tmp_path / "taken" / "notes.txt").read_text() == "mine"


def test_export_over_an_earlier_bundle_replaces_it(copy_of):
    b = copy_of("swingrl")
    bundles.export("swingrl-no-wm", b)
    assert not (b / "world_model.onnx").exists() and load_bundle(b).method == "swingrl-no-wm"
