"""Shared fixtures: free loopback ports, deterministic seeds, one torch thread per worker."""

from __future__ import annotations

import os
import random
from collections.abc import Callable

import numpy as np
import pytest

from tests import ports

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture
def free_udp_port() -> Callable[[], int]:
    """Call it to get a UDP port on 127.0.0.1 that was free a moment ago (:mod:`tests.ports`)."""
    return ports.free_udp_port


@pytest.fixture
def free_tcp_port() -> Callable[[], int]:
    """Call it to get a TCP port on 127.0.0.1 that was free a moment ago (:mod:`tests.ports`)."""
    return ports.free_tcp_port


@pytest.fixture(autouse=True)
def _seeded() -> None:
    random.seed(0)
    np.random.seed(0)
    try:
        import torch
    except ImportError:
        return
    torch.manual_seed(0)
    torch.set_num_threads(1)
