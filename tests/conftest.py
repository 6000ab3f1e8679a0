"""Shared fixtures for the test suite."""
import os

# One BLAS thread: the tests' problems are small, and several test processes share the cores.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded random generator (every test that draws numbers uses this or its own seed)."""
    return np.random.default_rng(0)
