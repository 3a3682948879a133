"""Benchmark modules; each registers its rows with :func:`testbed.bench.register`."""
