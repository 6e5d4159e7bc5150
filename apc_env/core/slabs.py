"""How a parallel kernel splits a batch of farms among numba's threads: one rule for the core's
control step and the env's fused adapters.

Farms are independent, so any split gives the same bits; the split only sets the cost. A few
large slabs per thread, each allocating its scratch rows once and writing a contiguous run of
every block, beat chunks of 32 or 64 farms: at 1024 to 16,384 farms the control step took 3-19 %
less time (alternated in one process), the adapters 3-9 %.
"""

from __future__ import annotations

import numba
from numba import njit

_TASKS_PER_THREAD = 4
"""Slabs a thread: enough to even out a thread that starts late, few enough to keep slabs large."""


def parallel_tasks() -> int:
    """Slabs of farms a parallel control step or adapter splits its batch into: four per thread of
    numba's configured count. Passed to the kernels as an argument: a kernel that asks numba for
    its thread count cannot be cached."""
    return _TASKS_PER_THREAD * numba.config.NUMBA_NUM_THREADS


@njit(cache=True, inline="always")
def slab_count(n_farms: int, n_tasks: int) -> int:  # pragma: no cover - compiled
    """How many slabs a parallel kernel splits ``n_farms`` farms into (``n_tasks``:
    :func:`parallel_tasks`); at least one, at most one a farm."""
    return max(1, min(n_farms, n_tasks))


@njit(cache=True, inline="always")
def slab_bounds(n: int, n_farms: int, count: int) -> tuple[int, int]:  # pragma: no cover - compiled
    """Farms ``b0 .. b1 - 1`` of slab ``n`` of ``count`` (:func:`slab_count`): consecutive slabs
    whose sizes differ by at most one farm, none empty."""
    return n * n_farms // count, (n + 1) * n_farms // count
