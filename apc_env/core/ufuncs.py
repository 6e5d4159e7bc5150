"""One function body for numpy arrays and numba scalars.

The physical laws (torque law, pitch law, wake deficits, added turbulence, estimator) are
written once, with ufunc operations only (``np.minimum``, ``np.sqrt``, arithmetic) and
:func:`select` for a branch. The numpy reference path calls them on (B, N) or (K, P)
arrays; the compiled kernels call the same functions, compiled by numba, on scalars inside
their loops. So the kernels never re-type a law: they share its source.

A law's transcendental functions are :func:`exp`, :func:`cbrt` and :func:`power`, not numpy's:
numpy computes ``np.exp``, ``np.cbrt``, ``np.log``, ``**`` and a dozen others of float64 with
its own SIMD code on CPUs with AVX-512, whose last bits differ from the C library's (``exp`` in
5 % of random inputs, ``cbrt`` in 49 %), and with the C library's elsewhere. A reset's steady
wake field then differed by CPU, and a closed loop carries one bit far: a leaderboard run on an
AVX-512 machine moved up to 1.7e-3 relative in a metric from the same run on an AVX2 one. These
three take the C library's functions everywhere (numba's scalar loops call them, on any CPU),
so the numpy path, the compiled one and any machine give the same bits.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
from numba import vectorize
from numba.extending import overload


def select(cond, a, b):
    """``a`` where ``cond`` else ``b``: ``np.where`` on arrays, a branch on numba scalars."""
    return np.where(cond, a, b)


@overload(select, inline="always")
def _select_scalar(cond, a, b):  # pragma: no cover - compiled by numba
    def impl(cond, a, b):
        return a if cond else b

    return impl


def generic(fn):
    """Mark ``fn`` as a generic law: numpy calls it as it is, numba compiles its own body.

    Registers ``fn`` as its own numba overload, so a kernel (or another generic law) that
    calls it on scalars gets the compiled twin of exactly this source.
    """

    def typer(*args):
        return fn

    typer.__signature__ = inspect.signature(fn)
    overload(fn, prefer_literal=False)(typer)
    return fn


@vectorize(["float64(float64)"], cache=True)
def _exp_libm(x):  # pragma: no cover - compiled
    return math.exp(x)


@vectorize(["float64(float64)"], cache=True)
def _cbrt_libm(x):  # pragma: no cover - compiled
    return np.cbrt(x)


@vectorize(["float64(float64, float64)"], cache=True)
def _power_libm(x, y):  # pragma: no cover - compiled
    return x**y


def exp(x, out=None):
    """``np.exp`` with the C library's bits on every CPU (see the module docstring): a ufunc of it on
    arrays (float64; ``out`` as numpy's), the intrinsic itself in compiled code."""
    return _exp_libm(x) if out is None else _exp_libm(x, out=out)


def cbrt(x):
    """``np.cbrt`` with the C library's bits on every CPU (:func:`exp`)."""
    return _cbrt_libm(x)


def power(x, y):
    """``x ** y`` with the C library's ``pow`` on every CPU (:func:`exp`); for a whole exponent of 2 or
    an exponent of 0.5 numpy's ``**`` is exact already (a square, a square root)."""
    return _power_libm(x, y)


@overload(exp, inline="always")
def _exp_scalar(x, out=None):  # pragma: no cover - compiled by numba
    return lambda x, out=None: np.exp(x)


@overload(cbrt, inline="always")
def _cbrt_scalar(x):  # pragma: no cover - compiled by numba
    return lambda x: np.cbrt(x)


@overload(power, inline="always")
def _power_scalar(x, y):  # pragma: no cover - compiled by numba
    return lambda x, y: x**y
