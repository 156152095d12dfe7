"""Shared fixtures: a private cache dir and tiny meshes so the suite runs fast."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest

try:  # one intra-op thread: predictable on shared 2-core machines (no OpenMP spin-waits)
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass

os.environ.setdefault("INFOTAXIS_BENCH_CACHE", tempfile.mkdtemp(prefix="itb-cache-"))

TINY_H = {"circle": 0.2, "hallway": 0.35}


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def tiny_circle():
    from infotaxis_bench.scenarios import get_scenario

    return get_scenario("circle", h=TINY_H["circle"])
