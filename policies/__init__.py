"""Policies: the Gymnasium environment over the closed loop, residual SAC, training."""
