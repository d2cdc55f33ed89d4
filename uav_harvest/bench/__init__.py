"""Benchmarks behind ``uav-harvest bench``; one module per benchmark, each with ``register(subparsers)``."""
