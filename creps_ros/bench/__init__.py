"""Benchmarks: scripts that print figures (``python -m creps_ros.bench.<name>``)."""
