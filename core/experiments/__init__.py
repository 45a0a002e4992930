"""Experiments built from the project's own parts (record, augment, train, evaluate)."""
