"""ASTM E1049 rainflow cycles of a load signal, compiled: the ``rainflow`` package's algorithm
(version 3.3, section 5.4.4 of ASTM E1049-85) as one numba loop.

:func:`cycles` returns the ranges and counts ``rainflow.extract_cycles`` yields, in its order
and to the bit (the same comparisons and the same subtraction for each range;
``tests/test_metrics.py`` holds it to the package on random, plateaued and short signals). The
package walks the signal in Python, a few microseconds a sample: the leaderboard's thrust DELs
(every turbine of every run) took more time than its simulations.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cycles"]


@njit(cache=True)
def _reversals(x: np.ndarray, out: np.ndarray) -> int:  # pragma: no cover - compiled
    """The values of ``rainflow.reversals(x)`` (x has at least two samples) into ``out``; their count.
    The first and last samples count; a sample equal to the one before is skipped."""
    n = x.size
    x_last, cur = x[0], x[1]
    d_last = cur - x_last
    out[0] = x_last
    k = 1
    last = cur
    for j in range(2, n):
        x_next = x[j]
        last = x_next
        if x_next == cur:
            continue
        d_next = x_next - cur
        if d_last * d_next < 0:
            out[k] = cur
            k += 1
        cur = x_next
        d_last = d_next
    out[k] = last  # the package yields the last sample (its index + 1) once the loop ends
    return k + 1


@njit(cache=True)
def _cycles(x: np.ndarray, ranges: np.ndarray, counts: np.ndarray) -> int:  # pragma: no cover - compiled
    """``rainflow.extract_cycles(x)``'s (range, count) pairs into ``ranges``/``counts``; their number."""
    rev = np.empty(x.size)
    n_rev = _reversals(x, rev)
    pts = np.empty(n_rev)  # the package's deque: pts[head:tail]
    head = tail = 0
    m = 0
    for r in range(n_rev):
        pts[tail] = rev[r]
        tail += 1
        while tail - head >= 3:
            x1, x2, x3 = pts[tail - 3], pts[tail - 2], pts[tail - 1]
            big_x = abs(x3 - x2)
            big_y = abs(x2 - x1)
            if big_x < big_y:
                break
            elif tail - head == 3:  # Y holds the starting point: a half cycle, the first point dropped
                ranges[m], counts[m] = abs(pts[head] - pts[head + 1]), 0.5
                m += 1
                head += 1
            else:  # a full cycle: the peak and valley of Y dropped
                ranges[m], counts[m] = abs(x1 - x2), 1.0
                m += 1
                pts[tail - 3] = pts[tail - 1]
                tail -= 2
    while tail - head > 1:  # the residue: half cycles
        ranges[m], counts[m] = abs(pts[head] - pts[head + 1]), 0.5
        m += 1
        head += 1
    return m


def cycles(series: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ranges, counts) of the rainflow cycles of a finite float signal of at least three samples,
    as ``rainflow.extract_cycles`` yields them (count 1 for a full cycle, 0.5 for a half one)."""
    x = np.ascontiguousarray(series, dtype=np.float64)
    ranges, counts = np.empty(x.size), np.empty(x.size)
    m = _cycles(x, ranges, counts)
    return ranges[:m], counts[:m]
