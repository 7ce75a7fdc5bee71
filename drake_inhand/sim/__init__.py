"""Simulation scenarios, the simulated diagram, simulate and replay runs."""
