"""Synthetic table-top scenes with ground truth (the benchmark's setups, reference §5)."""
