"""Benchmarks: simulator speed and tick time, MPC solve time, contact detection, event delivery."""
