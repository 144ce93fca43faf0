"""PID baseline (paper Sec. IV-D): payload position error → end-effector velocity, no anti-swing term.

u_xy = K_p e + K_i ∫e dt + K_d ė with e = p* - p̂_pl and ė = -v̂_pl; the vertical channel and the output
stage are the shared gate G (descend at v0, hold above the pins until aligned). Without swing feedback the
pendulum mode is left undamped, which is why this is the weak baseline once the start is perturbed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swingrl.agents.prior import CONTROL_DT, GateConfig, GatedController, integrate, payload_error, payload_velocity


@dataclass(frozen=True)
class PIDConfig:
    """Fixed gains, tuned once on L0.

    L0 starts at rest within 10 mm of the target, where nearly every gain set succeeds, so the grid (K_p ∈ 0.05–0.8,
    K_i ∈ 0–0.2, K_d ∈ 0–0.3, all ≥ 0 as for a plain PID) was scored on the L0 system with L1's start offsets
    (0–120 mm), tuning episodes 10000–10015: the kept gains seat all 16 strictly. K_p ≥ 0.2 or K_d ≥ 0.05 lost
    episodes to the undamped swing (timeouts, pin contact); slow tracking is the price of no swing feedback.
    """

    k_p: float = 0.1  # 1/s
    k_i: float = 0.1  # 1/s²
    k_d: float = 0.02  # 1 (on ė = -v̂_pl)
    integral_limit: float = 0.05  # m·s
    gate: GateConfig = field(default_factory=GateConfig)


class PID(GatedController):
    def __init__(self, config: PIDConfig = PIDConfig(), control_dt: float = CONTROL_DT):
        super().__init__(config.gate, control_dt)
        self.config = config
        self.integral = np.zeros(2)

    def reset(self, obs: dict) -> None:
        super().reset(obs)
        self.integral = np.zeros(2)

    def target(self, state: np.ndarray, obs: dict) -> np.ndarray:
        c = self.config
        u_xy = c.k_p * payload_error(state) + c.k_i * self.integral - c.k_d * payload_velocity(state)
        return np.array([*u_xy, -self.gate_config.descent_speed])

    def commit(self, action: np.ndarray, state: np.ndarray) -> None:
        self.integral = integrate(self.integral, payload_error(state), self.control_dt, self.config.integral_limit)
        super().commit(action, state)
