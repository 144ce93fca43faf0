"""Moved to :mod:`swingrl.rl.wm_train` (training code does not live in ``agents``).

A temporary re-export so that ``swingrl train-wm`` (cli.py) and ``swingrl.eval.wm_eval`` keep working until
their imports point at ``swingrl.rl.wm_train``; delete this module then."""

from swingrl.rl.wm_train import *  # noqa: F401,F403
from swingrl.rl.wm_train import TrainWMConfig, main  # noqa: F401
from swingrl.artifacts import git_commit  # noqa: F401  (rl/train.py imports it from here)
