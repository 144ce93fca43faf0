"""MPC baseline (paper Sec. IV-D): a finite-horizon plan on the nominal cable model, solved by OSQP each step.

Model, per horizontal axis, with x = [p_pl, v_pl, p_ee] relative to the target and the end-effector velocity
u held over each control period (the servo settles on its command within a few tens of ms, so at 10 Hz its
first-order response is modelled as a step): the payload is a translating pendulum of the nominal length,
p̈_pl = -(g/L)(p_pl - p_ee), ṗ_ee = u, discretised exactly (zero-order hold). The command issued now runs one
period later (actuation latency), so the plan starts from the state predicted one period ahead under the
command already queued. Constraints are those of G: |u| ≤ the speed limit and |u_k - u_{k-1}| ≤ the change
per step, so G passes the plan through unchanged. The QP is condensed over the inputs of both axes; its matrices
are built once and only q, l, u change per step (OSQP, warm-started). Vertical: the shared descent rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sparse

from swingrl import spaces
from swingrl.agents.prior import GateConfig, GatedController, payload_velocity
from swingrl.levels import NOMINAL_CABLE_LENGTH
from swingrl.sim.config import EnvConfig
from swingrl.sim.geometry import GRAVITY

# A solution that hit the iteration limit or is slightly inaccurate is still a feasible-enough plan; G
# enforces the bounds exactly afterwards.
_USABLE = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
           osqp.SolverStatus.OSQP_MAX_ITER_REACHED)


def pendulum_axis_model(cable_length: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x_{k+1} = A x_k + B u_k for x = [p_pl, v_pl, p_ee] and u = end-effector velocity (ZOH)."""
    w2 = GRAVITY / cable_length
    continuous = np.zeros((4, 4))
    continuous[:3, :3] = [[0.0, 1.0, 0.0], [-w2, 0.0, w2], [0.0, 0.0, 0.0]]
    continuous[2, 3] = 1.0
    discrete = scipy.linalg.expm(continuous * dt)
    return discrete[:3, :3], discrete[:3, 3]


@dataclass(frozen=True)
class MPCConfig:
    """Horizon and weights, tuned once on L0.

    Scored, like the PID, on the L0 system with L1's start offsets (tuning episodes 10000–10015), where every
    candidate seated all 16 strictly; among eight hand-picked weight sets the kept one had the lowest mean
    swing energy (0.6 mJ) without slowing the episode beyond ~55 steps.
    """

    horizon: int = 20  # control steps (2 s, longer than one pendulum period)
    cable_length: float = NOMINAL_CABLE_LENGTH  # m, the design model (the payload mass does not enter it)
    position_weight: float = 1.0  # on p_pl² (1/m²)
    velocity_weight: float = 1.0  # on v_pl² (s²/m²)
    swing_weight: float = 1.0  # on (p_pl - p_ee)² (1/m²)
    input_weight: float = 0.01  # on u² (s²/m²)
    input_change_weight: float = 1.0  # on (u_k - u_{k-1})² (s²/m²)
    gate: GateConfig = field(default_factory=GateConfig)


class MPC(GatedController):
    """Receding horizon: solve the plan every step from ŝ_t, execute its first command through G."""

    def __init__(self, config: MPCConfig = MPCConfig(), env: EnvConfig = EnvConfig()):
        super().__init__(config.gate, env)
        self.config = config
        n = config.horizon
        self.A, self.B = pendulum_axis_model(config.cable_length, self.control_dt)
        # Condensed prediction per axis: X = Φ x_1 + Γ U, rows k = 1..N of the predicted states.
        powers = [np.linalg.matrix_power(self.A, k) for k in range(n + 1)]
        self._phi = np.vstack([powers[k + 1] for k in range(n)])  # (3N, 3)
        gamma = np.zeros((3 * n, n))
        for k in range(n):
            for j in range(k + 1):
                gamma[3 * k : 3 * k + 3, j] = powers[k - j] @ self.B
        swing = np.array([1.0, 0.0, -1.0])
        q_state = (np.diag([config.position_weight, config.velocity_weight, 0.0])
                   + config.swing_weight * np.outer(swing, swing))
        q_bar = np.kron(np.eye(n), q_state)
        difference = np.eye(n) - np.eye(n, k=-1)  # rows u_k - u_{k-1}; u_{-1} enters through q and the bounds
        hessian = (gamma.T @ q_bar @ gamma + config.input_weight * np.eye(n)
                   + config.input_change_weight * difference.T @ difference)
        self._linear_state = gamma.T @ q_bar @ self._phi  # q = this @ x_1 - w_Δ u_{-1} e_0 (per axis)
        eye2 = np.eye(2)
        self._hessian = sparse.csc_matrix(np.triu(np.kron(eye2, hessian)))
        self._constraints = sparse.csc_matrix(np.vstack([np.eye(2 * n), np.kron(eye2, difference)]))
        speed, change = self.G.max_speed_xy, self.G.max_step[0]  # G's horizontal bounds
        self._bound = np.concatenate([np.full(2 * n, speed), np.full(2 * n, change)])
        self._solver = self._new_solver()

    def _new_solver(self) -> osqp.OSQP:
        """OSQP on the fixed matrices. Warm starts and adapted ρ carry over between solves, so each episode
        starts a fresh one: an episode's commands then do not depend on which episodes ran before it."""
        solver = osqp.OSQP()
        solver.setup(P=self._hessian, q=np.zeros(self._hessian.shape[0]), A=self._constraints,
                     l=-self._bound, u=self._bound, warm_starting=True, polishing=False, verbose=False,
                     eps_abs=1e-6, eps_rel=1e-6, max_iter=4000)
        return solver

    def reset(self, obs: dict) -> None:
        super().reset(obs)
        self._solver = self._new_solver()

    def solve(self, state: np.ndarray) -> np.ndarray:
        """The optimal (N, 2) horizontal velocity plan from ŝ_t, the queued command and the constraints."""
        n, pending = self.config.horizon, self.prev_action[:2]
        x0 = np.stack([state[spaces.PAYLOAD_OFFSET], payload_velocity(state), state[spaces.EE_OFFSET]])  # (3, 2)
        x1 = self.A @ x0 + np.outer(self.B, pending)  # after the queued command's period
        q = self._linear_state @ x1  # (N, 2)
        q[0] -= self.config.input_change_weight * pending
        shift = np.zeros((n, 2))
        shift[0] = pending  # the first rate constraint bounds u_0 - u_{-1}
        offset = np.concatenate([np.zeros(2 * n), shift.T.ravel()])
        self._solver.update(q=q.T.ravel(), l=offset - self._bound, u=offset + self._bound)
        result = self._solver.solve(raise_error=False)  # the status is checked below
        if result.info.status_val not in _USABLE:
            raise RuntimeError(f"MPC: OSQP returned {result.info.status!r}")
        return result.x.reshape(2, n).T

    def target(self, state: np.ndarray, obs: dict) -> np.ndarray:
        return np.array([*self.solve(state)[0], -self.gate_config.descent_speed])

    def state_dict(self) -> dict:
        """Refused: OSQP's warm start (the previous solution and its adapted ρ) shapes the next plan and cannot be
        read out, so a saved MPC would not continue bit for bit."""
        raise TypeError("an MPC controller's state cannot be saved: OSQP's warm start is not readable")
