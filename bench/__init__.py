"""Benchmarks: `make bench` (python -m bench [NAME ...]) writes one JSON per benchmark to bench/results/."""
