"""Shared fixtures. Tests never touch the network and write only under ``tmp_path``.

Inner loop: ``.venv/bin/python -m pytest -n 2 -m "not slow" -q`` leaves out the tests marked
``slow`` (each takes more than a few seconds: replays, training, many rendered frames); the full
suite, CI included, runs them all.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


# Fuzz profiles (tests/trust/test_trust_fuzz_*.py): DPI_FUZZ=long → 10 000 examples per suite; the
# default "short" runs a few hundred so CI stays fast. Registered only: other hypothesis tests keep
# their own settings; the fuzz modules apply the selected profile with @settings(parent=...).
def _register_fuzz_profiles() -> None:
    from hypothesis import HealthCheck, settings

    common = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
    settings.register_profile("dpi-fuzz-short", max_examples=300, **common)
    settings.register_profile("dpi-fuzz-long", max_examples=10_000, **common)


_register_fuzz_profiles()


def pytest_configure(config):
    """One torch thread per test process: under ``pytest -n 2`` several processes share the two
    cores, and torch's default of one OpenMP thread per core oversubscribes them (a 2 s detector
    test was measured at 457 s that way)."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return
    torch.set_num_threads(1)
