"""Rotor-effective wind of every rotor from its pairs' deficits (the numpy reference).

Sum-of-squares superposition of relative deficits at each rotor point, rotor-effective speed
as the cube root of the mean cube over the points (FLORIS's ``average_velocity``), added
turbulence as FLORIS: the largest of sqrt(TI0^2 + (overlap * TI_add)^2) over upstream
turbines, a point counting as overlapped above ``overlap_threshold_m_s`` of deficit.
"""

from __future__ import annotations

import numpy as np

from ..ufuncs import cbrt
from .turbulence import added_turbulence


def rotor_wind(p, consts, crespo, geo, ct_up, ti_up, speed_m_s, ambient_ti, shape, diameter_m, grouped=True):
    """(wind factor, turbulence intensity) of every rotor, (B, N) each, from the pairs ``geo``.

    ``ct_up``, ``ti_up``: each pair's upstream Ct and TI at emission; ``speed_m_s`` and
    ``ambient_ti`` (B,). ``grouped``: ``geo.waked``/``geo.group_start`` describe ``geo``.
    """
    model = p.model
    nflat = shape[0] * shape[1]
    npts = geo.r2_points_m2.shape[1]
    amplitude, profile = model.pair_terms(consts, ct_up, ti_up, geo.dx_m, diameter_m)
    deficit = model.point_deficit(amplitude[:, None], profile[:, None], geo.r2_points_m2)
    threshold = p.overlap_threshold_m_s / speed_m_s[geo.farm]
    overlap = np.count_nonzero(deficit > threshold[:, None], axis=1) * (1.0 / npts)
    ti_add = overlap * added_turbulence(crespo, ct_up, ambient_ti[geo.farm], geo.dx_m, diameter_m)
    ti_max = np.zeros(nflat)
    np.maximum.at(ti_max, geo.down, ti_add)
    ti = np.sqrt(ambient_ti[:, None] ** 2 + ti_max.reshape(shape) ** 2)
    fac = np.ones(nflat)
    if geo.down.size:
        if grouped:
            waked, starts = geo.waked, geo.group_start
        else:
            waked, starts = np.unique(geo.down, return_index=True)
        sumsq = np.add.reduceat(deficit * deficit, starts, axis=0)
        u_rel = np.maximum(1.0 - np.sqrt(sumsq), 0.0)
        fac[waked] = cbrt(np.mean(u_rel * u_rel * u_rel, axis=1))
    return fac.reshape(shape), ti


def delayed(ring: np.ndarray, head: np.ndarray, farm: np.ndarray, flat_up: np.ndarray,
            lag_whole: np.ndarray, lag_frac: np.ndarray) -> np.ndarray:
    """Values of a (L, B, N) ring at fractional lags back from each farm's newest sample ``head``."""
    length, bsz, nt = ring.shape
    pos = (head[farm] - lag_whole) % length
    i0 = pos * (bsz * nt) + flat_up
    i1 = i0 + np.where(pos == 0, (length - 1) * bsz * nt, -bsz * nt)
    flat = ring.reshape(-1)
    return (1.0 - lag_frac) * flat.take(i0) + lag_frac * flat.take(i1)
