"""The task-state and actor-observation layouts (the paper's observation table, tab:obs), defined once.

The 15-D task state s_t (rows 1–5) and the 25-D actor observation o_t = [ŝ_t, a_base, a_res_prev, ξ]
(rows 1–8) are flat float vectors; every consumer indexes them through the named slices below, never through
bare integers. ``STATE_SCALE`` / ``OBS_SCALE`` are the fixed per-entry normalisation scales (SI units).
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np

# --- 15-D task state --------------------------------------------------------------------------------------
SWING_OFFSET = slice(0, 2)  # r = p_pl,xy - p_ee,xy (m)                        row 1, camera + proprioception
SWING_RATE = slice(2, 4)  # ṙ (m/s)                                            row 1
HEIGHT_ERROR = slice(4, 5)  # Δz = payload height above its seated pose (m)     row 2, camera
PAYLOAD_VZ = slice(5, 6)  # ż_pl (m/s)                                          row 2
PAYLOAD_OFFSET = slice(6, 8)  # p_pl,xy - p*_xy (m)                             row 3, camera
TILT = slice(8, 9)  # angle between payload z-axis and world z (rad)             row 3
YAW = slice(9, 10)  # payload yaw about world z (rad)                            row 3
EE_OFFSET = slice(10, 12)  # p_ee,xy - p*_xy (m)                                row 4, proprioception
EE_VELOCITY = slice(12, 15)  # v_ee,xy and ż_ee (m/s)                           row 5, proprioception
STATE_DIM = 15

# Entries a camera packet carries (rows 1–3) and entries current proprioception supplies (rows 4–5).
CAMERA = slice(0, 10)
PROPRIO = slice(10, 15)
PROPRIO_DIM = 5
# … and the same entries inside the 5-D proprioception vector of an observation (obs["proprio"] = s_t[PROPRIO]).
PROPRIO_EE_OFFSET = slice(0, 2)
PROPRIO_EE_VELOCITY = slice(2, 5)

STATE_SCALE = np.array(
    [0.05, 0.05, 0.20, 0.20, 0.20, 0.10, 0.12, 0.12, 0.05, 0.10, 0.12, 0.12, 0.30, 0.30, 0.15]
)

# --- 25-D actor observation ------------------------------------------------------------------------------
OBS_STATE = slice(0, 15)  # ŝ_t (rows 1–5)
OBS_BASE_ACTION = slice(15, 18)  # a_base_t (row 6)
OBS_PREV_RESIDUAL = slice(18, 21)  # a_res_{t-1} (row 7)
OBS_CONTEXT = slice(21, 25)  # ξ = [L_eff, m, w_x, w_y] (row 8)
OBS_DIM = 25

CONTEXT_DIM = 4
CONTEXT_SCALE = np.array([0.5, 6.0, 5.0, 5.0])
# m/s: the normalisation scale of commands in o_t, the rig's default end-effector velocity limits
# (sim.config.ActuationLimits; a test holds the two equal). A scale, not a limit: the trained policies' inputs
# are normalised by it whatever limits a rig runs with.
ACTION_SCALE = np.array([0.30, 0.30, 0.15])
OBS_SCALE = np.concatenate([STATE_SCALE, ACTION_SCALE, ACTION_SCALE, CONTEXT_SCALE])


# --- entry names (an exported controller's metadata, logs): every entry named once, placed by the slices above --
def _entry_names(dim: int, *fields: tuple[str | tuple[str, ...], slice]) -> tuple[str, ...]:
    """A field is (names of its entries, slice), or (one name, slice): ``name`` for a single entry, ``name_x``,
    ``name_y`` (, ``name_z``) for a vector."""
    names: list[str | None] = [None] * dim
    for name, s in fields:
        size = s.stop - s.start
        if isinstance(name, tuple):
            given = name
        else:
            given = (name,) if size == 1 else tuple(f"{name}_{axis}" for axis in "xyz"[:size])
        if len(given) != size or any(names[k] is not None for k in range(s.start, s.stop)):
            raise AssertionError(f"names {given} do not fit the free entries {s}")
        names[s] = given
    if None in names:
        raise AssertionError(f"entries {[k for k, n in enumerate(names) if n is None]} have no name")
    return tuple(names)


STATE_NAMES = _entry_names(STATE_DIM, ("swing_offset", SWING_OFFSET), ("swing_rate", SWING_RATE),
                           ("height_error", HEIGHT_ERROR), ("payload_vz", PAYLOAD_VZ),
                           ("payload_offset", PAYLOAD_OFFSET), ("tilt", TILT), ("yaw", YAW),
                           ("ee_offset", EE_OFFSET), ("ee_velocity", EE_VELOCITY))
PROPRIO_NAMES = STATE_NAMES[PROPRIO]
CONTEXT_NAMES = ("cable_length", "payload_mass", "wind_x", "wind_y")  # ξ = [L_eff, m, w_x, w_y]
OBS_NAMES = _entry_names(OBS_DIM, (STATE_NAMES, OBS_STATE), ("base_action", OBS_BASE_ACTION),
                         ("prev_residual", OBS_PREV_RESIDUAL), (CONTEXT_NAMES, OBS_CONTEXT))


# --- what a controller observes -----------------------------------------------------------------------
class Observation(TypedDict):
    """One control step's observation of :class:`swingrl.sim.env.HoistEnv` (float64 arrays, SI units).

    A vector env returns the same keys with a leading (num_envs,) axis."""

    proprio: np.ndarray  # (PROPRIO_DIM,) end-effector offset from the target (x, y) and velocity (x, y, z), now
    packet: np.ndarray  # (STATE_DIM,) the newest received camera frame: the task state at its capture step, noisy
    observation_age: np.ndarray  # (1,) τ_t, control steps since that frame was captured (eq. 1)
    capture_step: np.ndarray  # (1,) c_t = t − τ_t
    context: np.ndarray  # (CONTEXT_DIM,) ξ = [L_eff, m, w_x, w_y]


OBSERVATION_KEYS = tuple(Observation.__annotations__)


def complete_with_proprio(state: np.ndarray, proprio: np.ndarray) -> np.ndarray:
    """Replace the end-effector entries by current proprioception and recompute r, ṙ (paper Sec. III-C).

    The camera measures the payload; r and ṙ are payload-minus-end-effector quantities, so they are rebuilt
    from the (estimated) payload position/velocity and the *current* end-effector position/velocity.
    Works on a single (15,) vector or a batch (..., 15); returns a new array.
    """
    if np.ndim(state) == 1 and np.ndim(proprio) == 1:  # one vector (every estimator, every step): plain floats
        s, p = np.asarray(state, dtype=float).tolist(), np.asarray(proprio, dtype=float).tolist()
        if len(s) != STATE_DIM or len(p) != PROPRIO_DIM:
            raise ValueError(f"need a {STATE_DIM}-D state and {PROPRIO_DIM}-D proprioception, "
                             f"got {len(s)} and {len(p)}")
        r, rate, payload, ee_v = SWING_OFFSET.start, SWING_RATE.start, PAYLOAD_OFFSET.start, EE_VELOCITY.start
        ee, ee_vp = PROPRIO_EE_OFFSET.start, PROPRIO_EE_VELOCITY.start
        vx, vy = s[rate] + s[ee_v], s[rate + 1] + s[ee_v + 1]  # ṙ + v_ee (at capture)
        s[PROPRIO] = p
        s[r], s[r + 1] = s[payload] - p[ee], s[payload + 1] - p[ee + 1]
        s[rate], s[rate + 1] = vx - p[ee_vp], vy - p[ee_vp + 1]
        return np.array(s)
    out = np.array(state, dtype=float, copy=True)
    payload_offset = out[..., PAYLOAD_OFFSET]  # p_pl - p*
    payload_vel_xy = out[..., SWING_RATE] + out[..., EE_VELOCITY][..., :2]  # ṙ + v_ee (at capture)
    out[..., PROPRIO] = proprio
    out[..., SWING_OFFSET] = payload_offset - out[..., EE_OFFSET]
    out[..., SWING_RATE] = payload_vel_xy - out[..., EE_VELOCITY][..., :2]
    return out


def kinematic_matrix(control_dt: float) -> np.ndarray:
    """K (15×15) with K·s = the increment of constant-velocity motion over one control period (positions only)."""
    k = np.zeros((STATE_DIM, STATE_DIM))

    def integrate(position: slice, velocity: slice) -> None:  # pairs entries up to the shorter slice
        for p, v in zip(range(position.start, position.stop), range(velocity.start, velocity.stop)):
            k[p, v] += control_dt

    integrate(SWING_OFFSET, SWING_RATE)
    integrate(HEIGHT_ERROR, PAYLOAD_VZ)
    integrate(PAYLOAD_OFFSET, SWING_RATE)  # payload velocity = ṙ + v_ee
    integrate(PAYLOAD_OFFSET, EE_VELOCITY)
    integrate(EE_OFFSET, EE_VELOCITY)
    return k


def actor_observation(state_estimate, base_action, prev_residual, context) -> np.ndarray:
    """Assemble o_t (25-D, SI units); normalise with ``OBS_SCALE`` where a network reads it."""
    return np.concatenate([state_estimate, base_action, prev_residual, context], axis=-1)
