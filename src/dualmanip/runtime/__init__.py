"""Simulated time, rates and latency-in-the-loop scheduling of method outputs."""
