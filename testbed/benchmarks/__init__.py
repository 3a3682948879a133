"""Benchmark modules; each registers its rows with :func:`testbed.benchmarks.registry.register`."""
