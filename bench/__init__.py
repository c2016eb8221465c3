"""Benchmarks that print their figures and write JSON (accuracy; performance later)."""
