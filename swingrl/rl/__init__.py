"""Reinforcement learning for the SwingRL residual policy (paper Sec. III-D, IV-B)."""
