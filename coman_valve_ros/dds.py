"""DDS domain isolation for processes on one machine (tests, benchmarks, missions): no rclpy import.

A process claims a free ``ROS_DOMAIN_ID`` with :func:`domain_coordinator.domain_id` (ament_cmake_ros' isolation:
a port held per domain), keeps it for its lifetime, and exports it with localhost-only discovery; the processes it
starts inherit the environment and join the same domain. Without it two runs at once on one machine (two pytest
runs, a benchmark next to a demo) hear each other's /clock and commands.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import AbstractContextManager
from typing import Any

from domain_coordinator import domain_id

DOMAIN_ID_ENV = 'ROS_DOMAIN_ID'
#: ROS's safe range of domain ids for Fast DDS on Linux (domain_coordinator hands out the same)
DOMAIN_COUNT = 100


class DomainClaim:
    """One domain id reserved through ``domain_coordinator`` until :meth:`release` (or the process's end)."""

    def __init__(self, start: int) -> None:
        self._reservation: AbstractContextManager[int] = domain_id(selector=_ids_from(start))
        self.domain_id = self._reservation.__enter__()

    def release(self) -> None:
        self._reservation.__exit__(None, None, None)


def _ids_from(start: int) -> Any:
    """domain_coordinator's selector: ids 1..100 in turn from a ``start``-derived one (a pid, not always 1: two
    processes starting together mostly try different ids first)."""
    ids: Iterator[int] = (1 + (start + k) % DOMAIN_COUNT for k in range(10 * DOMAIN_COUNT))
    return lambda: next(ids)


#: the claim this process holds (a new claim replaces it: one domain per process at a time)
_claim: DomainClaim | None = None


def claim_domain(start: int) -> int:
    """Claim a free domain id in 1..100, trying ids from a ``start``-derived one; held until the next claim or the
    process's end. All taken: the ``start``-derived id, unclaimed."""
    global _claim
    try:
        claim = DomainClaim(start)
    except RuntimeError:        # domain_coordinator: every id is held by some process
        return 1 + start % DOMAIN_COUNT
    previous, _claim = _claim, claim
    if previous is not None:
        previous.release()
    return claim.domain_id


def isolate_dds(domain_id: int | None = None) -> int:
    """Give this process its own DDS domain on localhost only; returns the domain id used.

    Unless given, the id is the first free one (see :func:`claim_domain`) from a pid-derived start. Child
    processes inherit the environment, so they join the same domain.
    """
    if domain_id is None:
        domain_id = claim_domain(os.getpid())
    os.environ[DOMAIN_ID_ENV] = str(domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    return domain_id
