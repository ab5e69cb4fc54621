"""Audit a preference data set for corrupted labels with cross-fitted R^3M deltas."""
