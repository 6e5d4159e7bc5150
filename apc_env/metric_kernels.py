"""Two metrics' loops compiled, to the bit: PJM's delay search and the in-service thrust spread.

Each equals its numpy reference in :mod:`apc_env.metrics` (``best_delay_numpy``,
``thrust_spread_numpy``) bitwise, which ``tests/test_metrics.py`` asserts: the same means,
standard deviations and products, each sum numpy's ``add.reduce`` of a contiguous row
(:func:`apc_env.core.sums.row_sum`), the same divisions. In numpy the delay search made five
small numpy calls for each of its 31 delays (about 1.6 ms a run) and the spread a dozen passes over
the (T, N) thrusts (about 0.9 ms): together half of a leaderboard run's metrics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from .core import sums
from .core.numba_cache import invalidate_stale_cache
from .core.sums import row_sum

invalidate_stale_cache(__file__, [Path(__file__), Path(sums.__file__)], "metric_kernels")

__all__ = ["best_delay", "thrust_spread_kn"]


@njit(cache=True)
def best_delay(sig, resp, max_lag, sample_s, max_delay_s):  # pragma: no cover - compiled
    """(correlation, delay score) at the delay d in 0 .. ``max_lag`` samples that maximises their sum (the
    first such d), for the contiguous float64 ``sig`` and ``resp`` (n >= max_lag + 3 samples each):
    ``corr(sig[:n - d], resp[d:])`` (0 where a standard deviation is 0), ``|d sample_s - max_delay_s| /
    max_delay_s``."""
    n = sig.size
    da, db, work = np.empty(n), np.empty(n), np.empty(n)
    best, best_corr, best_delay_score = -np.inf, 0.0, 0.0
    for d in range(max_lag + 1):
        m = n - d
        mean_a = row_sum(sig[:m]) / m
        mean_b = row_sum(resp[d:]) / m
        for i in range(m):
            da[i] = sig[i] - mean_a
            db[i] = resp[d + i] - mean_b
        for i in range(m):
            work[i] = da[i] * da[i]
        sa = np.sqrt(row_sum(work[:m]) / m)
        for i in range(m):
            work[i] = db[i] * db[i]
        sb = np.sqrt(row_sum(work[:m]) / m)
        corr = 0.0
        if sa > 0 and sb > 0:
            for i in range(m):
                work[i] = da[i] * db[i]
            corr = (row_sum(work[:m]) / m) / (sa * sb)
        delay = abs(d * sample_s - max_delay_s) / max_delay_s
        if corr + delay > best:
            best, best_corr, best_delay_score = corr + delay, corr, delay
    return best_corr, best_delay_score


@njit(cache=True)
def thrust_spread_kn(thrust_n, on):  # pragma: no cover - compiled
    """The time mean (over the T rows) of the standard deviation of the in-service turbines' thrusts (kN),
    from ``thrust_n`` (T, N) in N and ``on`` (T, N) bool, as ``thrust_spread_numpy`` computes it: thrusts
    divided by 1e3, each row's masked mean and variance over max(count, 1) (row sums pairwise, as numpy's
    ``sum(axis=1)``), their square roots' mean (a pairwise sum over T)."""
    t_len, n = thrust_n.shape
    f, work, spread = np.empty(n), np.empty(n), np.empty(t_len)
    for t in range(t_len):
        count = 0
        for i in range(n):
            f[i] = thrust_n[t, i] / 1e3
            work[i] = f[i] if on[t, i] else 0.0
            count += 1 if on[t, i] else 0
        m = max(count, 1)
        mean = row_sum(work) / m
        for i in range(n):
            d = f[i] - mean
            work[i] = d * d if on[t, i] else 0.0
        spread[t] = np.sqrt(row_sum(work) / m)
    return row_sum(spread) / t_len
