"""Reinforcement learning for the SwingRL residual policy (paper Sec. III-D, IV-B), and everything else that
learns from rollouts: ``wm_train`` trains the world model (offline with `swingrl train-wm`, or online through
:class:`~swingrl.rl.wm_train.WorldModelTrainer`). Agents (``swingrl.agents``) never import from this package."""
