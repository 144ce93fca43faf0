"""SwingRL: a MuJoCo benchmark and reference controller for cable-suspended hoisting."""

from swingrl.levels import LEVELS, get_level

__version__ = "0.1.0"


def _register() -> None:
    """SwingRL/Hoist-L0-v0 … L5 (the slide gantry) and SwingRL/Hoist-L0-iiwa14-v0 … L5 (the KUKA iiwa14 arm)."""
    import gymnasium as gym

    from swingrl.sim.config import EnvConfig

    for name in LEVELS:
        for suffix, kwargs in (("", {}), ("-iiwa14", {"config": EnvConfig(end_effector="iiwa14")})):
            env_id = f"SwingRL/Hoist-{name}{suffix}-v0"
            if env_id not in gym.registry:
                gym.register(id=env_id, entry_point="swingrl.sim.env:HoistEnv", kwargs={"level": name, **kwargs},
                             max_episode_steps=None, disable_env_checker=True)


_register()

__all__ = ["LEVELS", "get_level", "__version__"]
