"""Metrics over runs, evaluate, the bench and the benchmarks."""
