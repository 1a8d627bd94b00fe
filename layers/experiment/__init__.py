"""Experiments: scoring from ground truth, the papers' experiments, their tables and plots."""
