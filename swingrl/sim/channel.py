"""The camera channel: noise, per-episode delay and bursty loss (paper Sec. III-C, eq. 1).

A frame is captured every control step. Frame k carries the true task state at step k with Gaussian noise on
the camera-derived entries (rows 1–3, std = ``noise`` × the entry's scale) and is delivered at step k + d
unless the loss process drops it. Loss is a two-state Gilbert–Elliott chain: in the *bad* state frames are
lost; it leaves the bad state with probability 1/B per step (mean burst length B control steps) and enters
it with probability q = p/(1-p)·(1/B), so the stationary loss rate is p. With a constant delay frames arrive in
capture order, and the newest received frame has age

    τ_t = d           if frame t-d arrives at t,
    τ_t = τ_{t-1} + 1 otherwise,          c_t = t - τ_t              (eq. 1)

Initialisation: at reset the controller holds the frame of the reset state (c_0 = 0, τ_0 = 0); frame 0 is
never lost. The channel does not depend on what the camera sees, so an episode's whole channel — noise,
losses and the capture step c_t of every step — is drawn at reset (see :class:`ChannelRealisation`) and a
control step only looks it up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swingrl import spaces


@dataclass(frozen=True)
class ChannelParams:
    noise: float = 0.0  # fraction of spaces.STATE_SCALE
    delay: int = 0  # control periods
    loss_rate: float = 0.0  # stationary probability that a frame is lost
    mean_burst_length: float = 3.0  # control steps


@dataclass(frozen=True)
class ChannelRealisation:
    """One episode's channel draws for frames and steps 0 … horizon."""

    lost: np.ndarray  # (horizon + 1,) bool, frame k is lost
    noise: np.ndarray  # (horizon + 1, 15) additive noise in SI units (zero outside the camera entries)
    capture: np.ndarray  # (horizon + 1,) int, c_t: capture step of the newest frame received by step t


def gilbert_elliott_losses(rng: np.random.Generator, n: int, loss_rate: float, mean_burst_length: float) -> np.ndarray:
    """(n,) bool loss flags of a Gilbert–Elliott chain with stationary loss ``loss_rate``."""
    if not 0.0 <= loss_rate < 1.0:
        raise ValueError(f"loss_rate must lie in [0, 1), got {loss_rate}")
    if mean_burst_length < 1.0:
        raise ValueError(f"mean_burst_length must be >= 1 step, got {mean_burst_length}")
    u = rng.random(n + 1)  # fixed number of draws whatever the rate (paired episodes)
    lost = np.zeros(n, dtype=bool)
    if loss_rate == 0.0:
        return lost
    leave_bad = 1.0 / mean_burst_length
    enter_bad = loss_rate / (1.0 - loss_rate) * leave_bad
    if enter_bad > 1.0:
        raise ValueError(f"loss_rate {loss_rate} is unreachable with mean burst length {mean_burst_length}")
    bad = u[0] < loss_rate  # start in the stationary distribution
    for k in range(n):
        lost[k] = bad
        bad = (u[k + 1] >= leave_bad) if bad else (u[k + 1] < enter_bad)
    return lost


def realise(rng: np.random.Generator, params: ChannelParams, horizon: int) -> ChannelRealisation:
    lost = gilbert_elliott_losses(rng, horizon + 1, params.loss_rate, params.mean_burst_length)
    lost[0] = False
    noise = np.zeros((horizon + 1, spaces.STATE_DIM))
    draws = rng.standard_normal((horizon + 1, spaces.CAMERA.stop - spaces.CAMERA.start))
    noise[:, spaces.CAMERA] = params.noise * spaces.STATE_SCALE[spaces.CAMERA] * draws
    return ChannelRealisation(lost=lost, noise=noise, capture=capture_steps(lost, params.delay))


def capture_steps(lost: np.ndarray, delay: int) -> np.ndarray:
    """c_t for t = 0 … len(lost) - 1 (eq. 1): frame t - d arrives at t unless lost; the newest one is held.

    Frame 0 is held from the start (c_0 = 0), so steps before the first arrival keep c_t = 0.
    """
    if delay < 0:
        raise ValueError(f"delay must be >= 0 control periods, got {delay}")
    step = np.arange(len(lost))
    arriving = step - delay
    arrives = arriving >= 0
    arrives[arrives] = ~lost[arriving[arrives]]
    return np.maximum.accumulate(np.where(arrives, arriving, 0))
