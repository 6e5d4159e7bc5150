"""Gaussian wake deficit of Bastankhah and Porte-Agel (2014), as FLORIS v4's ``gauss.py``.

Near wake blended linearly into the far wake at x0, wake expansion k = ka TI + kb (Niayifar
and Porte-Agel 2016); defaults alpha 0.58, beta 0.077, ka 0.38, kb 0.004. No yaw, so the
wake is axisymmetric (sigma_y = sigma_z). The deficit of a pair at a rotor point is
``amplitude * exp(shape * r^2)``: :func:`pair_terms` gives (amplitude, shape) per pair,
:func:`point_deficit` the value at a point, both generic (numpy arrays or numba scalars).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..ufuncs import exp, generic, select


class GaussConstants(NamedTuple):
    alpha: float
    beta: float
    ka: float
    kb: float
    lateral_cutoff_sigmas: float
    cutoff_added_turbulence: float


def constants(p) -> GaussConstants:
    """The model's constants from :class:`~apc_env.core.wake.WakeParams`."""
    return GaussConstants(p.alpha, p.beta, p.ka, p.kb, p.lateral_cutoff_sigmas, p.cutoff_added_turbulence)


@generic
def wake_sigma_m(g: GaussConstants, ct, ti, dx_m, diameter_m: float):
    """Wake width (standard deviation, m) at a streamwise distance dx behind the rotor."""
    ct = np.minimum(np.maximum(ct, 1e-4), 0.9999)
    sq = np.sqrt(1.0 - ct)
    u_r_over_u = ct / (2.0 * (1.0 - sq))
    sigma0 = 0.5 * diameter_m * np.sqrt(u_r_over_u / (1.0 + sq))
    x0 = diameter_m * (1.0 + sq) / (1.4142135623730951 * (4.0 * g.alpha * ti + 2.0 * g.beta * (1.0 - sq)))
    ramp_up = np.minimum(np.maximum(dx_m / x0, 0.0), 1.0)
    near = (1.0 - ramp_up) * 0.501 * diameter_m * np.sqrt(ct / 2.0) + ramp_up * sigma0
    far = (g.ka * ti + g.kb) * (dx_m - x0) + sigma0
    return select(dx_m < x0, near, far)


@generic
def pair_terms(g: GaussConstants, ct, ti, dx_m, diameter_m: float):
    """(amplitude, shape) of each pair's deficit: amplitude * exp(shape * r^2) at distance r."""
    sigma = wake_sigma_m(g, ct, ti, dx_m, diameter_m)
    ct = np.minimum(np.maximum(ct, 0.0), 0.9999)
    inv_s2 = 1.0 / (sigma * sigma)
    amplitude = 1.0 - np.sqrt(np.maximum(1.0 - (0.125 * diameter_m**2) * ct * inv_s2, 0.0))
    return amplitude, -0.5 * inv_s2


@generic
def point_deficit(amplitude, shape, r2_m2):
    """Relative deficit at squared distance ``r2_m2`` from the wake centre line."""
    return amplitude * exp(shape * r2_m2)


@generic
def cutoff_terms(g: GaussConstants, ambient_ti, diameter_m: float):
    """The per-farm part of :func:`lateral_cutoff_m`: (earliest far-wake onset x0_min, growth rate
    of the widest wake). The compiled wake tick computes it once per farm, not per pair."""
    ti_max = np.sqrt(ambient_ti * ambient_ti + g.cutoff_added_turbulence * g.cutoff_added_turbulence)
    x0_min = diameter_m / (1.4142135623730951 * (4.0 * g.alpha * ti_max + 2.0 * g.beta))
    return x0_min, g.ka * ti_max + g.kb


@generic
def cutoff_from_terms(g: GaussConstants, dx_m, x0_min, growth, diameter_m: float):
    """:func:`lateral_cutoff_m` from its per-farm terms (:func:`cutoff_terms`)."""
    sigma_max = growth * np.maximum(dx_m - x0_min, 0.0) + 0.354 * diameter_m
    return 0.5 * diameter_m + g.lateral_cutoff_sigmas * sigma_max


@generic
def lateral_cutoff_m(g: GaussConstants, dx_m, ambient_ti, diameter_m: float):
    """Lateral distance beyond which a pair's deficit is negligible, so the pair is dropped.

    An upper bound of the wake width: the far-wake expansion at the largest turbulence a
    rotor can see (ambient plus ``cutoff_added_turbulence``), from the earliest far-wake
    onset (Ct -> 1) and the widest initial width (0.354 D at Ct -> 1). Beyond R plus
    ``lateral_cutoff_sigmas`` of that width the deficit is below exp(-8) of its peak.
    """
    x0_min, growth = cutoff_terms(g, ambient_ti, diameter_m)
    return cutoff_from_terms(g, dx_m, x0_min, growth, diameter_m)
