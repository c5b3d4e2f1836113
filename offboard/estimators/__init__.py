"""Estimators of signals the controllers need but do not measure (the Levant differentiator of (5.11))."""
