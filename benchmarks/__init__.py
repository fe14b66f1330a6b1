"""Benchmarks: speed measured as ratios (to real time, or to a baseline), printed, never asserted."""
