"""Shared fixtures for the test suite."""
import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded random generator (every test that draws numbers uses this or its own seed)."""
    return np.random.default_rng(0)
