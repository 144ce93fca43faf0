"""The reward (swingrl.sim.task.reward_terms with RewardConfig): each term, its bounds and signs, and the
ordering of returns on scripted episodes — a prompt strict seating is best, waiting never pays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swingrl.rollout import play
from swingrl.sim.config import EnvConfig, RewardConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.task import FAILURES, outcome, potential, reward, reward_terms

from helpers import Scripted, calm, descend

CFG = RewardConfig()
RUNNING = outcome(seated=False, premature_contact=False, failure=None)
HORIZON = EnvConfig().episode_steps


# --- each term --------------------------------------------------------------------------------------------
def test_strict_seating_earns_the_bonus_and_premature_contact_forfeits_it():
    strict = reward_terms(CFG, -0.1, -0.05, outcome(seated=True, premature_contact=False, failure=None))
    broad = reward_terms(CFG, -0.1, -0.05, outcome(seated=True, premature_contact=True, failure=None))
    assert strict.success == CFG.success > 0 and broad.success == 0.0
    assert strict.failure == broad.failure == strict.timeout == broad.timeout == 0.0
    assert strict.total - broad.total == pytest.approx(CFG.success)


@pytest.mark.parametrize("failure", [f for f in FAILURES if f != "timeout"])
def test_every_failure_is_penalised(failure):
    terms = reward_terms(CFG, -0.2, -0.3, outcome(seated=False, premature_contact=False, failure=failure))
    assert terms.failure == CFG.failure < 0 and terms.timeout == 0.0 and terms.success == 0.0
    assert terms.total < CFG.failure + 1.0  # the penalty is not shaped away


def test_timeout_is_penalised_less_than_a_failure():
    terms = reward_terms(CFG, -0.2, -0.3, outcome(seated=False, premature_contact=False, failure="timeout"))
    assert terms.timeout == CFG.timeout < 0 and terms.failure == 0.0
    assert CFG.failure < CFG.timeout


def test_every_step_costs_time():
    assert reward_terms(CFG, 0.0, 0.0, RUNNING).time == -CFG.time_cost < 0
    assert reward(CFG, 0.0, 0.0, RUNNING) == pytest.approx(-CFG.time_cost)  # aligned and still: waiting costs


def test_potential_is_bounded():
    rng = np.random.default_rng(0)
    for d, theta in zip(rng.uniform(0, 2.0, 500), rng.uniform(0, math.pi / 2, 500)):
        assert -(CFG.alignment + CFG.swing) <= potential(CFG, d, theta) <= 0.0
    assert potential(CFG, 0.0, 0.0) == 0.0
    assert potential(CFG, 10.0, 1.0) == -(CFG.alignment + CFG.swing)


def test_shaping_is_bounded_and_zero_at_a_terminal_state():
    rng = np.random.default_rng(1)
    low = -(CFG.alignment + CFG.swing)
    for before, after in rng.uniform(low, 0.0, (500, 2)):
        assert abs(reward_terms(CFG, before, after, RUNNING).shaping) <= -low
    seated = outcome(seated=True, premature_contact=False, failure=None)
    assert reward_terms(CFG, -0.3, -0.7, seated).shaping == pytest.approx(0.3)  # Φ(terminal) = 0


def test_shaping_rewards_approaching_the_target_and_penalises_swing():
    def shaping(d0, th0, d1, th1):
        return reward_terms(CFG, potential(CFG, d0, th0), potential(CFG, d1, th1), RUNNING).shaping

    assert shaping(0.04, 0.02, 0.03, 0.02) > 0  # closer to the target
    assert shaping(0.03, 0.02, 0.04, 0.02) < 0  # farther away
    assert shaping(0.02, 0.02, 0.02, 0.04) < 0  # swinging more
    assert shaping(0.02, 0.04, 0.02, 0.02) > 0  # swing damped


def test_standing_still_never_pays():
    """γΦ − Φ = (1 − γ)|Φ| is the most a step of standing still can earn; the time cost exceeds it."""
    for phi in np.linspace(-(CFG.alignment + CFG.swing), 0.0, 11):
        assert reward(CFG, phi, phi, RUNNING) < 0


# --- returns of scripted episodes -------------------------------------------------------------------------
def scripted_rewards(end: str, at: int) -> list[float]:
    """A payload that approaches the target over 40 steps while its swing decays, then holds aligned, ending at
    step ``at`` with ``end`` ∈ strict, broad, timeout, failure."""
    def state(t):
        return 0.06 * max(0.0, 1.0 - t / 40), 0.06 * math.exp(-t / 30)

    phi = potential(CFG, *state(0))
    rewards = []
    for t in range(1, at + 1):
        result = RUNNING
        if t == at:
            result = {"strict": outcome(True, False, None), "broad": outcome(True, True, None),
                      "timeout": outcome(False, False, "timeout"),
                      "failure": outcome(False, False, "workspace_exit")}[end]
        after = potential(CFG, *state(t))
        rewards.append(reward(CFG, phi, after, result))
        phi = after
    return rewards


def episode_return(rewards: list[float], gamma: float) -> float:
    return sum(r * gamma**t for t, r in enumerate(rewards))


@pytest.mark.parametrize("gamma", [0.99, 1.0])
def test_prompt_strict_seating_is_best_and_a_late_one_beats_none(gamma):
    g = lambda end, at: episode_return(scripted_rewards(end, at), gamma)  # noqa: E731
    prompt, after_15_s, last_step = g("strict", 60), g("strict", 150), g("strict", HORIZON - 1)
    never = max(g("timeout", HORIZON), g("failure", 60), g("failure", 5))  # no seating at all
    assert prompt > after_15_s > last_step > never
    assert after_15_s - never > 1.0  # a late seating is clearly worth it
    assert prompt - max(never, g("broad", 60)) > 3.0  # clearly the best
    assert g("strict", 60) > g("broad", 60) > g("timeout", HORIZON)  # contact-free insertion first
    assert g("timeout", HORIZON) > g("failure", 5)  # failing early is no way out


@pytest.mark.parametrize("gamma", [0.99, 1.0])
def test_every_step_of_waiting_lowers_the_return(gamma):
    returns = [episode_return(scripted_rewards("strict", t), gamma) for t in range(45, HORIZON, 15)]
    assert np.all(np.diff(returns) < 0)
    assert episode_return(scripted_rewards("timeout", HORIZON), gamma) < 0  # hovering aligned does not pay


# --- the env pays what the rules say ----------------------------------------------------------------------
def test_env_rewards_a_strict_seating_and_penalises_a_workspace_exit():
    env = HoistEnv("L1")
    seat = play(env, Scripted(descend()), scenario=calm("L1"))
    assert seat.outcome["success_strict"]
    assert seat.rewards[-1] - CFG.success == pytest.approx(-CFG.time_cost, abs=1.0)  # + bounded shaping
    assert all(r < CFG.success / 2 for r in seat.rewards[:-1])
    exit_ = play(env, Scripted(lambda s, i: np.array([0.3, 0.0, 0.0])), scenario=calm("L1"))
    assert exit_.outcome["failure"] == "workspace_exit"
    assert exit_.rewards[-1] <= CFG.failure + 1.0
    assert seat.returns(0.99) > exit_.returns(0.99)
