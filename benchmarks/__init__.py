"""Benchmarks: one plain script per figure, run as ``python -m benchmarks.<name>``."""
