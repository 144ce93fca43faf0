"""SwingRL: a MuJoCo benchmark and reference controller for cable-suspended hoisting."""

from swingrl.levels import LEVELS, get_level

__version__ = "0.1.0"


def _register() -> None:
    import gymnasium as gym

    for name in LEVELS:
        env_id = f"SwingRL/Hoist-{name}-v0"
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="swingrl.sim.env:HoistEnv", kwargs={"level": name},
                         max_episode_steps=None, disable_env_checker=True)


_register()

__all__ = ["LEVELS", "get_level", "__version__"]
