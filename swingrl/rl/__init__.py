"""Training: everything that learns from rollouts. ``wm_train`` trains the world model (offline with
`swingrl train-wm`, or online through :class:`~swingrl.rl.wm_train.WorldModelTrainer`); the residual PPO trainer
lives here too. Agents (``swingrl.agents``) never import from this package."""
