"""The laws' transcendental functions take the C library's bits, on arrays and in compiled code alike
(``apc_env.core.ufuncs``): numpy's own float64 exp, cbrt and pow differ from them on AVX-512 CPUs."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from apc_env.core.ufuncs import cbrt, exp, power

RNG = np.random.default_rng(7)
X = RNG.uniform(-30.0, 5.0, 4000)
POS = RNG.uniform(1e-3, 50.0, 4000)
EXPONENTS = RNG.uniform(-3.0, 3.0, 4000)


@njit(cache=False)
def _compiled(x, p, e):
    out = np.empty((3, x.size))
    for k in range(x.size):
        out[0, k], out[1, k], out[2, k] = exp(x[k]), cbrt(p[k]), power(p[k], e[k])
    return out


def test_arrays_take_the_c_library_bits():
    assert np.array_equal(exp(X), [math.exp(v) for v in X])
    assert np.array_equal(cbrt(POS), [math.cbrt(v) for v in POS])
    assert np.array_equal(power(POS, EXPONENTS), [math.pow(a, b) for a, b in zip(POS, EXPONENTS)])


def test_compiled_calls_give_the_same_bits_as_the_arrays():
    got = _compiled(X, POS, EXPONENTS)
    assert np.array_equal(got[0], exp(X)) and np.array_equal(got[1], cbrt(POS))
    assert np.array_equal(got[2], power(POS, EXPONENTS))


def test_exp_writes_into_out_and_broadcasts_like_numpy():
    out = np.empty(5)
    assert exp(np.zeros(5), out=out) is out and np.array_equal(out, np.ones(5))
    assert power(np.array([[2.0], [4.0]]), 0.5).shape == (2, 1)
    assert float(exp(0.0)) == 1.0
    assert float(cbrt(27.0)) == math.cbrt(27.0)  # 3.0000000000000004: the C library's, not the nearest double
