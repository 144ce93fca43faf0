"""PID baseline (paper Sec. IV-D): payload position error → end-effector velocity, no anti-swing term.

u_xy = K_p e + K_i ∫e dt + K_d ė with e = p* - p̂_pl and ė = -v̂_pl; the vertical channel and the output
stage are the shared gate G (descend at v0, hold above the pins until aligned). Without swing feedback the
pendulum mode is left undamped, which is why this is the weak baseline once the start is perturbed.

This is the prior's law (eq. prior) with K_s = 0, K_e = K_p and K_v = -K_d, so :class:`PID` *is* an
:class:`~swingrl.agents.prior.AntiSwingPrior` with those gains: the integral, reset and commit code is the
prior's own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swingrl.agents.prior import AntiSwingPrior, GateConfig, PriorConfig
from swingrl.sim.config import EnvConfig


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

    def as_prior(self) -> PriorConfig:
        """The same law as prior gains: K_e = K_p, K_i, K_s = 0 (no swing feedback), K_v = -K_d."""
        return PriorConfig(k_e=self.k_p, k_i=self.k_i, k_s=0.0, k_v=-self.k_d, integral_limit=self.integral_limit,
                           gate=self.gate)


class PID(AntiSwingPrior):
    def __init__(self, config: PIDConfig = PIDConfig(), env: EnvConfig = EnvConfig()):
        super().__init__(config.as_prior(), env)
        self.pid_config = config
