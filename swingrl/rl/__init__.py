"""Reinforcement learning for the SwingRL residual policy (paper Sec. III-D, IV-B), and everything else that
learns from rollouts: ``wm_train`` trains the world model (offline with `swingrl train-wm`, or online through
:class:`~swingrl.rl.wm_train.WorldModelTrainer`). The top floor below the entry points (DESIGN.md, "Floors"): it
builds on agents, rollouts and evaluation, and nothing below it imports it (``tests/test_layers.py``)."""
