"""Wake-added turbulence of Crespo and Hernandez (1996), with FLORIS v4's ``gch.yaml`` coefficients.

``TI_add = c a^ai TI0^initial (x / D)^downstream`` with the axial induction a of the
upstream rotor; FLORIS combines it over upstream turbines as the largest of
sqrt(TI0^2 + (overlap TI_add)^2). Generic (numpy arrays or numba scalars).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..ufuncs import generic, power


class CrespoConstants(NamedTuple):
    ti_constant: float
    ti_ai: float
    ti_initial: float
    ti_downstream: float


def constants(p) -> CrespoConstants:
    return CrespoConstants(p.ti_constant, p.ti_ai, p.ti_initial, p.ti_downstream)


@generic
def added_turbulence(c: CrespoConstants, ct, ambient_ti, dx_m, diameter_m: float):
    """Crespo-Hernandez wake-added turbulence intensity at dx behind a rotor of thrust Ct."""
    return added_turbulence_factored(c, ct, power(ambient_ti, c.ti_initial), downstream_factor(c, dx_m, diameter_m))


@generic
def downstream_factor(c: CrespoConstants, dx_m, diameter_m: float):
    """``(x / D) ** downstream``, the part of :func:`added_turbulence` that depends on the distance only
    (the compiled wake tick keeps it per pair of a farm whose direction is fixed)."""
    return power(np.maximum(dx_m, 1.0) / diameter_m, c.ti_downstream)


@generic
def added_turbulence_factored(c: CrespoConstants, ct, ambient_factor, distance_factor):
    """:func:`added_turbulence` from ``TI0 ** ti_initial`` and :func:`downstream_factor`, which the compiled
    wake tick takes once per farm and once per pair of a fixed farm (the product in the order the whole law
    multiplies it, so the same bits)."""
    a = 0.5 * (1.0 - np.sqrt(1.0 - np.minimum(np.maximum(ct, 0.0), 0.9999)))
    return c.ti_constant * power(a, c.ti_ai) * ambient_factor * distance_factor


@generic
def wake_turbulence_sigma_m_s(gain: float, wind_speed_m_s, ti, ambient_ti):
    """Std (m/s) of wake-generated turbulence at a rotor: gain * U * sqrt(TI^2 - TI0^2)."""
    return gain * wind_speed_m_s * np.sqrt(np.maximum(ti * ti - ambient_ti * ambient_ti, 0.0))
