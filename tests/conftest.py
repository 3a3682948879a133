"""Shared fixtures. Tests never touch the network and write only under ``tmp_path``."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
