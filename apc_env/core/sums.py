"""numpy's pairwise sum in compiled code, to the bit: what a kernel that must equal a numpy sum calls.

numpy's ``add.reduce`` of a contiguous row sums blocks of up to 128 items with eight accumulators
and splits longer rows in halves recursively; :func:`pairwise_sum` walks the same tree, and
:func:`farm_sum` inlines the one leaf of a farm's row (at most :data:`LEAF_SIZE` turbines) into its
caller. The env's compiled adapters, the reward (:mod:`apc_env.scoring`) and the baselines'
compiled planners use them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["LEAF_SIZE", "farm_sum", "pairwise_sum", "row_sum"]

LEAF_SIZE = 128
"""The longest row numpy sums in one leaf of its pairwise tree (which :func:`farm_sum` inlines)."""


@njit(cache=True, inline="always")
def _leaf_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of ``a[lo:lo + n]`` for n <= 128: a plain loop below 8 items, else
    eight accumulators combined as a tree, then the remainder."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    whole = n - n % 8
    while i < whole:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _left_size(n: int) -> int:
    """The size of the left half numpy splits n > 128 items into: half, rounded down to a multiple of 8."""
    half = n // 2
    return half - half % 8


@njit(cache=True)
def pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:
    """``a[lo:lo + n]`` summed as numpy's ``add.reduce`` sums a contiguous row, to the bit.

    numpy splits a row of more than 128 items into two halves recursively and adds the two
    sums; this walks the same tree with an explicit stack (numba cannot cache a recursive
    function), so farms of any size sum as numpy sums them.
    """
    if n <= 128:
        return _leaf_sum(a, lo, n)
    frame_lo = np.empty(64, np.int64)
    frame_n = np.empty(64, np.int64)
    left_sum = np.empty(64)
    in_right = np.zeros(64, np.bool_)
    top = 0
    frame_lo[0], frame_n[0] = lo, n
    while True:
        # descend along left halves until a leaf: its sum is the left sum of the frame on top
        cur_lo, cur_n = frame_lo[top], frame_n[top]
        while _left_size(cur_n) > 128:
            cur_n = _left_size(cur_n)
            top += 1
            frame_lo[top], frame_n[top], in_right[top] = cur_lo, cur_n, False
        value = _leaf_sum(a, cur_lo, _left_size(cur_n))
        # ascend: a left sum starts its right half; a right sum completes its frame
        while True:
            if in_right[top]:
                value = left_sum[top] + value
            else:
                left_sum[top], in_right[top] = value, True
                half = _left_size(frame_n[top])
                right_lo, right_n = frame_lo[top] + half, frame_n[top] - half
                if right_n > 128:
                    top += 1
                    frame_lo[top], frame_n[top], in_right[top] = right_lo, right_n, False
                    break
                value = left_sum[top] + _leaf_sum(a, right_lo, right_n)
            if top == 0:
                return value
            top -= 1


@njit(cache=True, inline="always")
def farm_sum(a: np.ndarray, n: int) -> float:
    """``np.add.reduce`` of a farm's row ``a[:n]``, n <= :data:`LEAF_SIZE`: the identity 0.0
    plus the one leaf, all inlined into the caller. No call and no branch to the general
    :func:`pairwise_sum` in the caller's body: with one there (as in :func:`row_sum`), the
    reward kernel's five sums per farm cost 2.6 x as much (92 against 35 us over 1024 farms,
    alternated in one process)."""
    return 0.0 + _leaf_sum(a, 0, n)


@njit(cache=True, inline="always")
def row_sum(a: np.ndarray) -> float:
    """``np.add.reduce`` of a 1-D row: the identity 0.0 plus the pairwise sum.

    Inlined into its callers, with the leaf of a farm's row (n <= 128) called directly: a
    call per sum costs more than the nine additions of a 3 x 3 farm.
    """
    n = a.size
    if n <= 128:
        return 0.0 + _leaf_sum(a, 0, n)
    return 0.0 + pairwise_sum(a, 0, n)

