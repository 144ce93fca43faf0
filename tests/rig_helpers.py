"""Scripted pieces for the rig runtime tests: a recording agent, message builders, a HoistEnv playing the rig."""

from __future__ import annotations

import numpy as np

from swingrl.agents.base import Agent
from swingrl.agents.estimators import HoldLast
from swingrl.rig.config import SupervisorConfig
from swingrl.rig.messages import CameraPacket, Context, Proprio
from swingrl.rig.runtime import RigController
from swingrl.rig.simrig import step_messages

START, DT = 10.0, 0.1  # rig time of tick 0, control period


class Recorder(HoldLast):
    """Hold-last that remembers every observation it estimated from and every command it was told of."""

    def __init__(self):
        self.resets, self.seen, self.commands = 0, [], []

    def reset(self, obs):
        self.resets += 1
        self.seen, self.commands = [], []

    def estimate(self, obs):
        self.seen.append({k: np.array(v) for k, v in obs.items()})
        return super().estimate(obs)

    def record_command(self, action):
        self.commands.append(np.array(action))

    @property
    def ages(self) -> list[int]:
        return [int(o["observation_age"][0]) for o in self.seen]

    @property
    def steps(self) -> list[int]:
        """The agent's step index of each estimate (capture step + age)."""
        return [int(o["capture_step"][0] + o["observation_age"][0]) for o in self.seen]


class Constant:
    """A controller that proposes a fixed velocity (its gate passes it through), to see what the supervisor does."""

    def __init__(self, velocity):
        self.velocity = np.asarray(velocity, dtype=float)

    def reset(self, obs):
        pass

    def target(self, state, obs):
        return self.velocity.copy()

    def gate(self, target, state):
        return np.array(target, dtype=float)

    def commit(self, action, state):
        pass


def scripted(velocity=(0.1, 0.0, -0.04), supervisor: SupervisorConfig = SupervisorConfig(), **kwargs):
    """(controller started at START, its recorder, its controller) with a Constant proposal."""
    recorder, controller = Recorder(), Constant(velocity)
    rig = RigController(lambda: Agent(recorder, controller), supervisor, **kwargs)
    rig.start(START)
    return rig, recorder, controller


def at(step: float) -> float:
    return START + step * DT


def proprio(t: float, x: float = 0.0, y: float = 0.0, z: float = 1.0, v=(0.0, 0.0, 0.0)) -> Proprio:
    return Proprio(t, (x, y, z), tuple(v))


def camera(t: float, x: float = 0.01, y: float = 0.0, height: float = 0.3) -> CameraPacket:
    return CameraPacket(t, (0.0, 0.0), (0.0, 0.0), height, 0.0, (x, y), 0.0, 0.0)


CONTEXT = Context(0.0, 0.5, 6.0, (0.0, 0.0))


def feed(rig: RigController, *messages, arrival: float) -> None:
    for m in messages:
        rig.on_message(m, arrival)


def ready(rig: RigController, step: int = 0, **camera_kwargs):
    """Give a started controller proprio, context and a packet captured at ``step``, then tick at ``step``."""
    feed(rig, proprio(at(step)), CONTEXT, camera(at(step), **camera_kwargs), arrival=at(step))
    return rig.tick(at(step))


class SimulatedRig:
    """A HoistEnv episode playing the rig: at each step the messages its channel delivers then (proprioception and
    context stamped now, the newly received camera frame stamped at its capture step)."""

    def __init__(self, level: str, episode: int, seed: int = 0):
        from swingrl.sim.env import HoistEnv

        self.env = HoistEnv(level)
        self.obs, self.info = self.env.reset(seed=seed, options={"episode": episode})
        self.t, self.capture, self.done = 0, None, False

    def messages(self) -> list:
        """What the simulated rig process sends at this step (``swingrl.rig.simrig.step_messages``)."""
        sent, self.capture = step_messages(self.env, self.obs, self.info, at, self.t,
                                           -1 if self.capture is None else self.capture)
        return sent

    def step(self, command) -> None:
        self.obs, _, terminated, truncated, self.info = self.env.step(np.asarray(command, dtype=float))
        self.t += 1
        self.done = terminated or truncated
