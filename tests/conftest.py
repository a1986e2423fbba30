"""Shared fixtures: free loopback ports, deterministic seeds, one torch thread per worker; the
missions run one at a time."""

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


MISSION_DIRS = ("e2e", "system")
"""Test folders whose tests fly whole missions or boot systemd units: several processes each, on
real time. ``make test`` runs them one after another on one worker (``--dist loadgroup``), so no
two share the cores; on a 2-core CI machine two at once starved each other's cameras, links and
clocks, and each full run failed a different pair of their real-time bounds."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.parent.name in MISSION_DIRS and item.path.parent.parent.name == "tests":
            item.add_marker(pytest.mark.xdist_group("missions"))
