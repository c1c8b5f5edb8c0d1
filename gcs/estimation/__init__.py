"""Estimation: geodetic frames, one EKF per vehicle, range returns to obstacle points (pure layer)."""
