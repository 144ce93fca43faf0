"""Realistic one-line bugs and the tests that must catch them (issue #9). Run by hand from the repository root:

    python tests/mutants.py

Each mutation is applied to the source, the named tests run (they must fail), and the source is restored."""

import subprocess, sys, os
MUTATIONS = [
    ("latency removed", "swingrl/sim/config.py", "latency_steps: int = 1", "latency_steps: int = 0",
     "tests/test_env.py::test_commands_execute_one_control_period_late"),
    ("same cable length", "swingrl/sim/scenario.py", "cable_length=_uniform(u[0], level.cable_length)",
     "cable_length=_uniform(0.5, level.cable_length)", "tests/test_env.py::test_episodes_of_a_level_draw_their_own_physics_start_and_channel"),
    ("WM ignores age (torch)", "swingrl/agents/world_model.py", "            steps / self.normalisation.steps_scale,\n            (steps == 0).to(state.dtype),",
     "            0 * steps / self.normalisation.steps_scale,\n            0 * (steps == 0).to(state.dtype),", "tests/test_world_model.py::test_the_age_input_changes_the_prediction_in_torch_and_numpy"),
    ("WM ignores age (numpy)", "swingrl/agents/world_model.py", "(steps_since_measurement / self.steps_scale, float(steps_since_measurement == 0))",
     "(0.0, 0.0)", "tests/test_world_model.py::test_the_age_input_changes_the_prediction_in_torch_and_numpy"),
    ("lambda default changed", "swingrl/rl/wm_train.py", "nll_weight: float = 0.25", "nll_weight: float = 0.5",
     "tests/test_world_model.py::test_loss_matches_a_hand_computation_with_the_papers_weights"),
    ("lambda in formula", "swingrl/rl/wm_train.py", "huber + cfg.nll_weight * nll", "huber + 0.5 * nll",
     "tests/test_world_model.py::test_loss_matches_a_hand_computation_with_the_papers_weights"),
    ("swing energy potential dropped", "swingrl/sim/task.py", "float(kinetic + mass * gravity * cable_length * (1.0 - math.cos(theta)))",
     "float(kinetic)", "tests/test_outcome.py"),
    ("shaping sign flipped", "swingrl/sim/task.py", "shaping=cfg.discount * after - potential_before",
     "shaping=potential_before - cfg.discount * after", "tests/test_reward.py"),
    ("potential sign flipped", "swingrl/sim/task.py", "    return -(cfg.alignment * min(", "    return (cfg.alignment * min(",
     "tests/test_reward.py"),
    ("failure penalty dropped", "swingrl/sim/task.py", "failure=cfg.failure if failed else 0.0", "failure=0.0",
     "tests/test_reward.py"),
    ("timeout penalty dropped", "swingrl/sim/task.py", "timeout=cfg.timeout if result.truncated else 0.0", "timeout=0.0",
     "tests/test_reward.py"),
    ("bonus after premature contact", "swingrl/sim/task.py", "return Outcome(seated, seated and not premature_contact,",
     "return Outcome(seated, seated,", "tests/test_reward.py tests/test_outcome.py"),
    ("PID control period default", "swingrl/agents/methods.py", "return Agent(HoldLast(), PID(env=env))", "return Agent(HoldLast(), PID())",
     "tests/test_controllers.py -k control_period"),
    ("acceleration limit removed", "swingrl/sim/core.py",
     "v = v_prev + np.minimum(np.maximum(applied - v_prev, self._min_dv), self._max_dv)", "v = applied",
     "tests/test_env.py::test_the_executed_command_is_rate_limited"),
    ("camera noise dropped", "swingrl/sim/core.py", "self.frames[ids, t] = self.state[sel] + self.noise[ids, t]",
     "self.frames[ids, t] = self.state[sel]", "tests/test_channel.py::test_received_packets_carry_the_camera_noise_of_their_frame"),
    ("swing mean frozen", "swingrl/agents/prior.py",
     "self.swing_mean = np.array([mx + k * ((px - rx) - mx), my + k * ((py - ry) - my)])", "pass",
     "tests/test_controllers.py::test_prior_swing_mean_is_a_low_pass_of_the_swing_offset"),
    ("WM period unchecked", "swingrl/agents/methods.py", "load_artifact(checkpoint)[0], control_dt=env.control_dt)", "load_artifact(checkpoint)[0])",
     "tests/test_controllers.py -k control_period"),
]
env = dict(os.environ, PYTHONPATH=os.getcwd())
missed = 0
for name, path, old, new, tests in MUTATIONS:
    src = open(path).read()
    assert src.count(old) == 1, (name, src.count(old))
    open(path, "w").write(src.replace(old, new))
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests.split()],
                           capture_output=True, text=True, env=env)
        missed += r.returncode == 0
        print(f"{'CAUGHT' if r.returncode != 0 else 'MISSED'}  {name}: {r.stdout.strip().splitlines()[-1]}")
    finally:
        open(path, "w").write(src)
sys.exit(1 if missed else 0)
