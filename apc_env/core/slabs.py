"""How a parallel kernel splits a batch of farms among numba's threads: one split for the core's
kernels and the env's fused adapters (how many threads a call gets is :mod:`.threads`'s rule).

When threads run is :mod:`.threads`'s rule (``SimParams.num_threads``): numba's parallel loops
make every thread of the call meet at a barrier, so on a machine whose cores are busy with other
work a descheduled thread holds up every step (the 1024-farm vector env ran 7-15 x slower with
numba's default of one thread per core beside other jobs).

Farms are independent, so any split gives the same bits; the split only sets the cost. A few
large slabs per thread, each allocating its scratch rows once and writing a contiguous run of
every block, beat chunks of 32 or 64 farms: at 1024 to 16,384 farms the control step took 3-19 %
less time (alternated in one process), the adapters 3-9 %.
"""

from __future__ import annotations

from typing import Any, Callable

import numba
from numba import njit

_TASKS_PER_THREAD = 4
"""Slabs a thread: enough to even out a thread that starts late, few enough to keep slabs large."""


def parallel_tasks(num_threads: int) -> int:
    """Slabs of farms a parallel control step or adapter on ``num_threads`` threads splits its batch
    into: four a thread. Passed to the kernels as an argument: a kernel that asks numba for its
    thread count cannot be cached."""
    return _TASKS_PER_THREAD * num_threads


def call_threaded(num_threads: int, kernel: Callable[..., Any], *args: Any) -> Any:
    """``kernel(*args)`` (a ``parallel=True`` kernel) on ``num_threads`` of numba's threads.

    numba's thread count is a setting of the calling thread, read when a parallel loop starts
    (``numba.set_num_threads``); it is set for this call and put back after it, so the caller's
    own numba code keeps its count. A compiled kernel cannot set it itself and stay cached."""
    saved = numba.get_num_threads()
    if saved == num_threads:
        return kernel(*args)
    numba.set_num_threads(num_threads)
    try:
        return kernel(*args)
    finally:
        numba.set_num_threads(saved)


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
