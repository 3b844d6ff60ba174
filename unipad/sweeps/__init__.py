"""Multirun sweeps: the per-job wrapper, the collation of results and the end-of-sweep summary."""
