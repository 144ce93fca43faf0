"""Reinforcement learning for the SwingRL residual policy (paper Sec. III-D, IV-B), and everything else that
learns from rollouts: ``wm_train`` trains the world model (offline with `swingrl train-wm`, or online through
:class:`~swingrl.rl.wm_train.WorldModelTrainer`). Floor 5 (DESIGN.md, "Floors"): it builds on
agents, rollouts and evaluation; only the rig runtime and the entry points are above it (``tests/test_layers.py``)."""
