"""HoistEnv: one hoisting episode as a ``gymnasium.Env`` (a thin wrapper over :class:`HoistCore` with N = 1).

Observation (a ``Dict``; what a real controller has):
  ``proprio`` (5)          end-effector offset from the target (x, y) and velocity (x, y, z), now
  ``packet`` (15)          the newest received camera frame: the task state at its capture step, with noise
  ``observation_age`` (1)  τ_t, control steps since that frame was captured (eq. 1)
  ``capture_step`` (1)     c_t = t - τ_t
  ``context`` (4)          ξ = [L_eff, m, w_x, w_y] (known in simulation, measured on the rig)
(the keys of :class:`swingrl.spaces.Observation`). Action: end-effector Cartesian velocity command (m/s), clipped
to ``EnvConfig.limits``; NaN/inf, a bool or complex dtype or a wrong shape raises ``ValueError``. ``info`` (built by
:meth:`HoistCore.info`, the same keys in the vector env) carries ``episode_index`` and ``seed``
(``info["episode"]`` is left to Gymnasium's ``RecordEpisodeStatistics`` and SB3's ``Monitor``), ``step``, the
privileged true ``state`` (15-D), ``swing_angle`` (rad), ``swing_energy`` (J), ``observation_age``,
``premature_contact`` and the clipped ``command``; at episode end also ``success_broad``, ``success_strict``
and ``failure`` (None or one of ``swingrl.sim.task.FAILURES``).

``reset(seed=s, options={"episode": i})`` plays episode i of the level under benchmark seed s (a pure function
of (level, i, s); whole numbers 0 ≤ i < 2⁶³ and 0 ≤ s < 2³², anything else is a ``ValueError``, as in the vector
env); ``reset(seed=s)`` draws a fresh episode index (``swingrl.episodes.FRESH``) from the env's generator;
``reset(options={"scenario": sc})`` plays a hand-made :class:`~swingrl.sim.scenario.Scenario` (tests, studies).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces as gym_spaces

from swingrl import spaces
from swingrl.episodes import BENCHMARK_SEED, FRESH
from swingrl.levels import Level, get_level
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.core import EnvConfig, HoistCore, validate_episode, validate_seed


def observation_space() -> gym_spaces.Dict:
    inf = np.inf
    return gym_spaces.Dict({
        "proprio": gym_spaces.Box(-inf, inf, (spaces.PROPRIO_DIM,), np.float64),
        "packet": gym_spaces.Box(-inf, inf, (spaces.STATE_DIM,), np.float64),
        "observation_age": gym_spaces.Box(0.0, inf, (1,), np.float64),
        "capture_step": gym_spaces.Box(0.0, inf, (1,), np.float64),
        "context": gym_spaces.Box(-inf, inf, (spaces.CONTEXT_DIM,), np.float64),
    })


def action_space(config: EnvConfig) -> gym_spaces.Box:
    v = config.limits.max_speed
    return gym_spaces.Box(-v, v, (3,), np.float64)


class HoistEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, level: str | Level = "L0", config: EnvConfig | None = None, render_mode: str | None = None,
                 render_size: tuple[int, int] = (240, 320)):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.level = get_level(level)
        self.config = (config or EnvConfig()).for_level(self.level)  # a level may set its own horizon
        self.render_mode = render_mode
        self.render_size = render_size
        self.observation_space = observation_space()
        self.action_space = action_space(self.config)
        self.core = HoistCore(1, self.config)
        self.benchmark_seed = BENCHMARK_SEED
        self.scenario: scenario_lib.Scenario | None = None
        self._renderer = self._renderer_model = self._render_data = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})  # every argument is checked before anything changes
        seed = None if seed is None else validate_seed(seed)
        episode = validate_episode(options.pop("episode"), "options['episode']") if "episode" in options else None
        scenario = options.pop("scenario", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; supported: 'episode', 'scenario'")
        if scenario is not None and scenario.wind_xy.shape[0] < self.config.episode_steps + 1:
            raise ValueError("scenario was sampled for a shorter horizon than this env's episode_steps")
        super().reset(seed=seed)
        if seed is not None:
            self.benchmark_seed = seed
        if episode is None:
            episode = int(FRESH.draw(self.np_random))
        if scenario is None:
            scenario = scenario_lib.sample(self.level, episode, self.benchmark_seed,
                                           horizon=self.config.episode_steps, control_dt=self.config.control_dt)
        self.scenario = scenario
        self.core.reset([0], [self.scenario])
        return self._obs(), self._info()

    def step(self, action):
        if self.scenario is None:
            raise RuntimeError("call reset() before step()")
        if self.core.done[0]:
            raise RuntimeError("the episode has ended; call reset() before step()")
        core = self.core
        if np.shape(action) != (3,):  # one env, one command; core.step would also take a batch of one
            raise ValueError(f"action must have shape (3,) (end-effector velocity vx, vy, vz in m/s), "
                             f"got shape {np.shape(action)}")
        core.step(action)
        terminated, truncated = bool(core.terminated[0]), bool(core.truncated[0])
        info = self._info()
        if terminated or truncated:
            info.update(_first(core.outcome_info()))
        return self._obs(), float(core.reward[0]), terminated, truncated, info

    def _obs(self) -> spaces.Observation:
        return {k: v[0] for k, v in self.core.observation().items()}

    def _info(self) -> dict:
        return _first(self.core.info())

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self.scenario is None:
            raise RuntimeError("call reset() before render()")
        model = self.core.models[0]
        if self._renderer is None or self._renderer_model is not model:  # each episode compiles its own model
            import mujoco

            self.close()
            h, w = self.render_size
            self._renderer, self._renderer_model = mujoco.Renderer(model, height=h, width=w), model
            self._render_data = mujoco.MjData(model)
        _, data = self.core.mj_data(0, self._render_data)
        self._renderer.update_scene(data, camera="side")
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _first(batched: dict[str, np.ndarray]) -> dict:
    """Simulation 0 of a core ``info`` dict: Python scalars for per-simulation scalars, arrays for vectors."""
    return {k: (v[0] if v.dtype == object or v.ndim > 1 else v[0].item()) for k, v in batched.items()}
