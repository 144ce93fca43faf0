"""Realistic one-line bugs and the tests that must catch them. From the repository root:

    python tests/mutants.py            # every mutation
    python tests/mutants.py --quick    # one mutation of every group, a few minutes on 2 cores (.ci/run)
    python tests/mutants.py --only "world model"    # the mutations whose group or name contains the text

The working tree is never edited: the repository is copied into a temporary folder (``COPIED``; ``LINKED`` folders
are symlinked, read-only data), each mutation is applied to the copy, and its tests run there with the copy first
on PYTHONPATH (checked before any mutation: ``swingrl`` must import from the copy, not from the editable install).
The selected tests must pass on the unmutated copy, and fail under every mutation. One line per mutation; the
exit status is 1 when a mutation was MISSED, its source line is gone (STALE) or the baseline fails.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("swingrl", "tests", "benchmarks", "scripts", "requirements", "pyproject.toml", "README.md", "mkdocs.yml")
LINKED = ("checkpoints", "docs")
TIMEOUT_S = 600  # per mutation: a mutation that hangs its tests counts as caught (they did not pass)


class Mutation(NamedTuple):
    group: str
    name: str
    path: str
    old: str  # must occur exactly once in the file
    new: str
    tests: str  # test files and node ids, separated by spaces (no options: the baseline runs them all at once)
    quick: bool = False  # in the --quick subset (one per group at least)


ENDINGS = " ".join(f"tests/test_env.py::test_a_timeout_is_truncated_not_terminated_and_a_seating_or_failure_"
                   f"terminated_in_the_{kind}_env" for kind in ("single", "vector"))
BAD_KEYS = ("tests/test_inputs.py::test_both_envs_refuse_an_episode_index_that_is_not_a_whole_int64_index "
            "tests/test_inputs.py::test_both_envs_refuse_a_seed_that_is_not_a_32_bit_benchmark_seed")
CONTROL_PERIOD = ("tests/test_controllers.py::test_a_non_default_control_period_reaches_every_controller "
                  "tests/test_controllers.py::test_a_non_default_control_period_reaches_the_world_model")
T = "tests/test_trainer_behaviour.py::"
SURROGATE = T + "test_the_ppo_surrogate_normalises_the_advantages_and_clips_the_ratio_as_configured"
MUTATIONS = [
    # the simulator
    Mutation("sim", "latency removed", "swingrl/sim/config.py", "latency_steps: int = 1", "latency_steps: int = 0",
             "tests/test_env.py::test_commands_execute_one_control_period_late", quick=True),
    Mutation("sim", "same cable length", "swingrl/sim/scenario.py", "cable_length=_uniform(u[0], level.cable_length)",
             "cable_length=_uniform(0.5, level.cable_length)",
             "tests/test_env.py::test_episodes_of_a_level_draw_their_own_physics_start_and_channel"),
    Mutation("sim", "acceleration limit removed", "swingrl/sim/core.py",
             "v = v_prev + np.minimum(np.maximum(applied - v_prev, self._min_dv), self._max_dv)", "v = applied",
             "tests/test_env.py::test_the_executed_command_is_rate_limited"),
    Mutation("channel", "camera noise dropped", "swingrl/sim/core.py",
             "self.frames[ids, t] = self.state[sel] + self.noise[ids, t]", "self.frames[ids, t] = self.state[sel]",
             "tests/test_channel.py::test_received_packets_carry_the_camera_noise_of_their_frame", quick=True),
    Mutation("wind", "gust direction frozen", "swingrl/sim/wind.py",
             "direction = wind.direction + wind.direction_amplitude * _drift(",
             "direction = wind.direction + 0.0 * _drift(",
             "tests/test_env.py::test_gusts_drift_speed_and_direction_within_the_papers_bands", quick=True),
    Mutation("episode end", "single env: the horizon terminates", "swingrl/sim/env.py",
             "terminated, truncated = bool(core.terminated[0]), bool(core.truncated[0])",
             "terminated, truncated = bool(core.done[0]), False",
             ENDINGS, quick=True),
    Mutation("episode end", "vector env: the horizon terminates", "swingrl/sim/vector.py",
             "reward, terminated, truncated = core.reward.copy(), core.terminated.copy(), core.truncated.copy()",
             "reward, terminated, truncated = core.reward.copy(), core.done.copy(), 0 * core.done",
             ENDINGS),
    Mutation("episode end", "task: a timeout terminates", "swingrl/sim/task.py",
             "terminated = seated or (failure is not None and not truncated)",
             "terminated = seated or failure is not None", ENDINGS),
    Mutation("arm", "A4 target limit removed", "swingrl/sim/iiwa14.py",
             "        high[3] = math.radians(self.elbow_max_deg)\n", "",
             "tests/test_arm.py::test_the_arm_model_has_the_datasheet_ranges_speeds_and_target_limits", quick=True),
    # bad input
    Mutation("inputs", "index bound dropped (OverflowError)", "swingrl/sim/core.py", "or not 0 <= value < stop:",
             "or value < 0:", BAD_KEYS, quick=True),
    Mutation("inputs", "vector env truncates episode indices", "swingrl/sim/vector.py",
             "episodes = [validate_episode(e, f\"options['episodes'][{k}]\") for k, e in enumerate(listed)]",
             "episodes = [int(e) for e in listed]", BAD_KEYS.split()[0]),
    Mutation("inputs", "bool and complex actions accepted", "swingrl/sim/core.py",
             'if a.dtype.kind not in "fiu":', 'if a.dtype.kind not in "fiubc":',
             "tests/test_inputs.py::test_both_envs_refuse_bool_complex_and_string_actions"),
    Mutation("inputs", "render size unchecked", "swingrl/eval/render.py", "if cfg.width < 1 or cfg.height < 1:",
             "if False:", "tests/test_inputs.py::test_render_refuses_a_non_positive_size_in_one_line", quick=True),
    # outcome and reward
    Mutation("reward", "swing energy potential dropped", "swingrl/sim/task.py",
             "float(kinetic + mass * gravity * cable_length * (1.0 - math.cos(theta)))", "float(kinetic)",
             "tests/test_outcome.py"),
    Mutation("reward", "shaping sign flipped", "swingrl/sim/task.py", "shaping=cfg.discount * after - potential_before",
             "shaping=potential_before - cfg.discount * after", "tests/test_reward.py", quick=True),
    Mutation("reward", "potential sign flipped", "swingrl/sim/task.py", "    return -(cfg.alignment * min(",
             "    return (cfg.alignment * min(", "tests/test_reward.py"),
    Mutation("reward", "failure penalty dropped", "swingrl/sim/task.py", "failure=cfg.failure if failed else 0.0",
             "failure=0.0", "tests/test_reward.py"),
    Mutation("reward", "timeout penalty dropped", "swingrl/sim/task.py",
             "timeout=cfg.timeout if result.truncated else 0.0", "timeout=0.0", "tests/test_reward.py"),
    Mutation("reward", "bonus after premature contact", "swingrl/sim/task.py",
             "return Outcome(seated, seated and not premature_contact,", "return Outcome(seated, seated,",
             "tests/test_reward.py tests/test_outcome.py"),
    # controllers and the agent
    Mutation("controllers", "PID control period default", "swingrl/agents/methods.py",
             '"pid": lambda env: PID(env=env),', '"pid": lambda env: PID(),',
             CONTROL_PERIOD),
    Mutation("controllers", "swing mean frozen", "swingrl/agents/prior.py",
             "self.swing_mean = np.array([mx + k * ((px - rx) - mx), my + k * ((py - ry) - my)])", "pass",
             "tests/test_controllers.py::test_prior_swing_mean_is_a_low_pass_of_the_swing_offset"),
    Mutation("controllers", "WM period unchecked", "swingrl/agents/methods.py",
             "WorldModelEstimator(world_model, control_dt=env.control_dt)",
             "WorldModelEstimator(world_model)",
             CONTROL_PERIOD),
    Mutation("controllers", "residual added after the gate", "swingrl/agents/base.py",
             "            action = self.controller.gate(step.target + residual.velocity, step.state_estimate)",
             "            action = step.base_action + residual.velocity",
             "tests/test_controllers.py::test_the_agent_adds_the_residual_before_the_gate", quick=True),
    Mutation("controllers", "descent envelope without its forecast", "swingrl/agents/descent.py",
             "return max(norm(error_x, error_y), norm(error_x + speed_x * t, error_y + speed_y * t))",
             "return norm(error_x, error_y)",
             "tests/test_descent.py::test_a_command_opens_the_gate_only_where_the_forecast_stays_inside_the_clearance",
             quick=True),
    Mutation("controllers", "descent factor from G's hover height under a command", "swingrl/agents/descent.py",
             "factor = descent_factor(rule, state, hover_height=envelope.hover_height)",
             "factor = descent_factor(rule, state)",
             "tests/test_descent.py::test_under_a_command_the_descent_factor_ramps_from_the_envelopes_hover_height_not"
             "_gs"),
    Mutation("controllers", "committed descent never turns back", "swingrl/agents/descent.py",
             "        descent_steps = 0  # the pins are not in", "        descent_steps += 1  # the pins are not in",
             "tests/test_descent.py::test_a_committed_descent_starts_on_the_command_runs_at_its_speed_and_turns_back"
             "_when_the_payload_heads_off"),
    Mutation("controllers", "descent command without patience", "swingrl/agents/descent.py",
             "if phase.waited * self.control_dt > self.envelope.patience:", "if True:",
             "tests/test_descent.py::test_for_its_patience_below_the_approach_height_the_gate_is_the_papers_and_ignores"
             "_the_command"),
    Mutation("controllers", "the hold never climbs", "swingrl/agents/descent.py",
             "        return envelope.hold_gain * (envelope.hover_height - height), 0", "        return z, 0",
             "tests/test_descent.py::test_the_hold_climbs_back_to_the_hover_height_only_where_G_would_not_descend"),
    Mutation("controllers", "kinematic height ignores slack cables", "swingrl/agents/height.py",
             "        if not self.slack:\n            out[_HEIGHT]", "        if True:\n            out[_HEIGHT]",
             "tests/test_height.py::test_a_frame_far_above_the_kinematics_means_slack_cables_and_hands_the_height_to"
             "_the_camera"),
    # the world model
    Mutation("world model", "WM ignores age (torch)", "swingrl/rl/world_model_network.py",
             "            steps / self.normalisation.steps_scale,\n            (steps == 0).to(state.dtype),",
             "            0 * steps / self.normalisation.steps_scale,\n            0 * (steps == 0).to(state.dtype),",
             "tests/test_world_model.py::test_the_age_input_changes_the_prediction_in_torch_and_numpy", quick=True),
    Mutation("world model", "WM ignores age (numpy)", "swingrl/agents/world_model.py",
             "steps / self.steps_scale, (steps == 0).astype(float),", "0 * steps, 0 * steps,",
             "tests/test_world_model.py::test_the_age_input_changes_the_prediction_in_torch_and_numpy"),
    Mutation("world model", "lambda default changed", "swingrl/rl/wm_train.py", "nll_weight: float = 0.25",
             "nll_weight: float = 0.5",
             "tests/test_world_model.py::test_loss_matches_a_hand_computation_with_the_papers_weights"),
    Mutation("world model", "lambda in formula", "swingrl/rl/wm_train.py", "huber + cfg.nll_weight * nll",
             "huber + 0.5 * nll",
             "tests/test_world_model.py::test_loss_matches_a_hand_computation_with_the_papers_weights"),
    # the deployment bundle
    Mutation("bundle", "residual-bound metadata compared only by length", "swingrl/rig/bundle.py",
             'if name == "actor" and meta["residual_bound"] != data["residual_bound"]:',
             'if name == "actor" and len(meta["residual_bound"]) != len(data["residual_bound"]):',
             "tests/test_bundle_integrity.py::test_a_residual_bound_of_the_same_length_but_other_values_is_refused",
             quick=True),
    # the rig runtime and its supervisor
    Mutation("rig", "capture-instant interpolation weights reversed", "swingrl/rig/runtime.py",
             "return a + (t - stamps[i - 1]) / (stamps[i] - stamps[i - 1]) * (b - a)\n\n    def _packet_index",
             "return a + (stamps[i] - t) / (stamps[i] - stamps[i - 1]) * (b - a)\n\n    def _packet_index",
             "tests/test_rig_runtime.py::test_packet_end_effector_entries_interpolate_with_the_nearer_proprio_weighing_more",
             quick=True),
    Mutation("rig", "an older or missing schema version accepted", "swingrl/rig/messages.py",
             "if isinstance(version, bool) or version != SCHEMA_VERSION:",
             "if isinstance(version, bool) or (version is not None and version > SCHEMA_VERSION):",
             "tests/test_supervisor_properties.py::test_malformed_payloads_are_message_errors_in_one_short_line"),
    Mutation("rig", "early ticks ramp the command", "swingrl/rig/supervisor.py",
             "if self._base_step is None or step > self._base_step:", "if True:",
             "tests/test_supervisor.py::test_early_ticks_within_a_step_cannot_ramp_the_command_past_one_periods_change"),
    Mutation("rig", "a release stamped before the engagement releases", "swingrl/rig/supervisor.py",
             "if self.estop and stamp <= self.estop_stamp:", "if False:",
             "tests/test_supervisor.py::test_an_estop_release_stamped_before_the_engagement_or_from_the_future_does_not_release"),
    Mutation("rig", "stale proprio only at stop_after", "swingrl/rig/supervisor.py",
             "or proprio_age > cfg.proprio_stale_after:", "or proprio_age > cfg.stop_after:",
             "tests/test_supervisor_properties.py::test_without_proprio_the_dead_reckoned_box_still_holds_and_the_mode_stops"),
    Mutation("rig", "a non-finite proposal does not latch fault", "swingrl/rig/supervisor.py",
             'self.latch_fault("the policy proposed a non-finite command")', "pass",
             "tests/test_supervisor.py::test_a_nonfinite_policy_proposal_latches_fault_until_the_next_start"),
    Mutation("rig", "the box checked on the newest proprio, not dead-reckoned", "swingrl/rig/runtime.py",
             "return self.supervisor.command(action, mode, step, self._dead_reckoned(now))",
             "return self.supervisor.command(action, mode, step, self._proprio[-1].ee_position)",
             "tests/test_supervisor_properties.py::test_without_proprio_the_dead_reckoned_box_still_holds_and_the_mode_stops",
             quick=True),
    Mutation("rig", "a dead camera's missing heartbeat ignored", "swingrl/rig/supervisor.py",
             "if alive_age is not None and alive_age > cfg.proprio_stale_after:", "if False:",
             "tests/test_supervisor.py::test_a_dead_camera_pipeline_stops_at_once_while_its_lost_frames_are_bridged"),
    Mutation("rig", "the first camera packet not checked against the end effector", "swingrl/rig/supervisor.py",
             "if not hangs_below(packet, ee_position, cable_length):", "if False:",
             "tests/test_supervisor.py::test_the_first_camera_packet_must_show_a_payload_hanging_from_the_end_effector"),
    # the plate cameras
    Mutation("cameras", "occlusion ignored", "swingrl/sim/cameras.py",
             "        if len(candidates):  # the corners and the centre of each tag must be in sight",
             "        if False:",
             "tests/test_cameras.py::test_a_ray_cast_hides_exactly_the_tag_behind_an_occluder", quick=True),
    Mutation("cameras", "tags seen from behind", "swingrl/sim/cameras.py",
             "        seen = (self.inside & (self.view_angle_deg <= cfg.max_view_angle_deg) & (self.min_side >= cfg.min_tag_pixels)",
             "        seen = (self.inside & (self.min_side >= cfg.min_tag_pixels)",
             "tests/test_cameras.py::test_at_rest_every_camera_sees_the_four_top_tags_and_the_side_tag_turned_to_it_at_a"
             "_grazing_angle"),
    Mutation("cameras", "cables never cross a tag", "swingrl/sim/cameras.py",
             "    test_cables = model is not None and cfg.cables_break_tags", "    test_cables = False",
             "tests/test_cameras.py::test_a_cable_drawn_across_a_tag_hides_it_though_its_corners_and_centre_are_in_sight"),
    Mutation("cameras", "blinded camera still sees", "swingrl/sim/camera_channel.py",
             "            detections = [d for d in detections if d.camera != 0]", "            pass",
             "tests/test_camera_channel.py::test_a_blinded_single_camera_loses_every_frame_from_then_on_and_the_age"
             "_grows"),
    Mutation("cameras", "a calibration's pose not checked rigid", "swingrl/rig/calibration.py",
             "    if not np.allclose(pose[3], [0, 0, 0, 1]) or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) \\",
             "    if False \\",
             "tests/test_perceive.py::test_a_calibration_file_that_does_not_fit_is_one_line_naming_the_file"),
    Mutation("cameras", "an image's stamp not checked finite", "swingrl/rig/images.py",
             "    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not math.isfinite(stamp):",
             "    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)):",
             "tests/test_perceive.py::test_an_image_round_trips_and_every_damaged_payload_is_refused"),
    Mutation("cameras", "the end effector carried forward without limit", "swingrl/rig/perceive.py",
             "            if k > 0 and stamp - self._stamps[k - 1] <= MAX_PROPRIO_GAP:", "            if k > 0:",
             "tests/test_perceive.py::test_the_end_effector_at_a_capture_is_exact_interpolated_or_carried_forward_briefly"),
    # PPO and the trainer
    Mutation("ppo", "advantage normalisation removed", "swingrl/rl/ppo.py", "if cfg.normalise_advantages:",
             "if False:", SURROGATE, quick=True),
    Mutation("ppo", "PPOConfig.clip ignored", "swingrl/rl/ppo.py",
             "-advantages * ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)", "-advantages * ratio.clamp(0.8, 1.2)",
             SURROGATE),
    Mutation("trainer", "timeout bootstrap dropped", "swingrl/rl/collector.py",
             "final_values[t, [group.ids[k] for k in trunc_ids]] = v",
             "final_values[t, [group.ids[k] for k in trunc_ids]] = 0.0",
             T + "test_a_timeout_bootstraps_from_the_critics_value_of_the_final_observation", quick=True),
    Mutation("trainer", "curriculum gate fed broad success", "swingrl/rl/collector.py",
             'end = EpisodeEnd(t, group.ids[k], bool(infos["final_info"]["success_strict"][k]),',
             'end = EpisodeEnd(t, group.ids[k], bool(infos["final_info"]["success_broad"][k]),',
             T + "test_the_curriculum_gate_counts_strict_successes_only", quick=True),
    Mutation("trainer", "pipelined level change while the other group steps", "swingrl/rl/collector.py",
             "            else:  # another group may be stepping: each takes the new level before its next step",
             "            elif False:",
             "tests/test_collector.py::test_a_pipelined_run_follows_the_curriculum_in_every_group"),
    Mutation("trainer", "workers' episodes recorded worker by worker", "swingrl/rl/process_collector.py",
             "for step, sim, end in sorted(ends, key=lambda e: e[:2]):", "for step, sim, end in ends:",
             "tests/test_process_collector.py::"
             "test_finished_episodes_reach_the_curriculum_in_order_and_a_ramp_advance_the_next_rollout"),
    Mutation("trainer", "validation on the benchmark episodes", "swingrl/rl/validation.py",
             "for episode in VALIDATION.indices(snapshot.episodes):", "for episode in range(snapshot.episodes):",
             T + "test_validation_plays_the_first_episodes_of_the_validation_range", quick=True),
]


def make_copy(folder: Path) -> Path:
    copy = folder / "repo"
    copy.mkdir()
    for name in COPIED:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, copy / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        elif source.exists():
            shutil.copy2(source, copy / name)
    for name in LINKED:
        if (ROOT / name).exists():
            (copy / name).symlink_to(ROOT / name, target_is_directory=True)
    return copy


def pytest_run(copy: Path, env: dict, tests: list[str]) -> tuple[int, str]:
    """(exit status, a summary: the count line and the first failure's reason)."""
    command = [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider", *tests]
    try:
        r = subprocess.run(command, cwd=copy, env=env, capture_output=True, text=True, timeout=TIMEOUT_S,
                           check=False)
    except subprocess.TimeoutExpired:
        return 124, f"timed out after {TIMEOUT_S} s"
    lines = (r.stdout.strip() or r.stderr.strip() or "(no output)").splitlines()
    failure = next((line for line in lines if line.startswith(("FAILED", "ERROR"))), "")
    return r.returncode, lines[-1].strip("= ") + (f" | {failure[:160]}" if failure else "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the quick subset (one mutation per group)")
    parser.add_argument("--only", default="", help="only the mutations whose group or name contains this text")
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if (m.quick or not args.quick) and args.only in f"{m.group} {m.name}"]
    if not chosen:
        print(f"error: no mutation's group or name contains {args.only!r}")
        return 2
    started = time.time()
    with tempfile.TemporaryDirectory(prefix="swingrl-mutants-") as folder:
        copy = make_copy(Path(folder))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(copy), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep), PYTHONDONTWRITEBYTECODE="1")
        where = subprocess.run([sys.executable, "-c", "import swingrl; print(swingrl.__file__)"], cwd=copy, env=env,
                               capture_output=True, text=True, check=False).stdout.strip()
        if not Path(where).resolve().is_relative_to(copy.resolve()):
            print(f"error: swingrl imports from {where!r}, not from the copy {copy}; nothing was mutated")
            return 1
        code, last = pytest_run(copy, env, list(dict.fromkeys(t for m in chosen for t in m.tests.split())))
        if code != 0:
            print(f"error: the selected tests fail without any mutation: {last}")
            return 1
        bad = 0
        for m in chosen:
            path = copy / m.path
            source = path.read_text()
            if source.count(m.old) != 1:
                bad += 1
                print(f"STALE   [{m.group}] {m.name}: its line occurs {source.count(m.old)} times in {m.path}")
                continue
            path.write_text(source.replace(m.old, m.new))
            try:
                code, last = pytest_run(copy, env, m.tests.split())
            finally:
                path.write_text(source)
            bad += code == 0
            print(f"{'CAUGHT' if code != 0 else 'MISSED'}  [{m.group}] {m.name}: {last}", flush=True)
    groups = len({m.group for m in chosen})
    print(f"{len(chosen)} mutations in {groups} groups, {bad} missed or stale, {time.time() - started:.0f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
