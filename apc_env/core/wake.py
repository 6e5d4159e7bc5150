"""Gaussian wake deficit (Bastankhah and Porte-Agel 2014) and Crespo-Hernandez added turbulence.

The equations and default coefficients follow FLORIS v4's ``gauss.py`` velocity model (near
wake blended linearly into the far wake at x0, Niayifar and Porte-Agel 2016 expansion
k = ka TI + kb) and ``crespo_hernandez.py`` with the coefficients of FLORIS's ``gch.yaml``.
Deficits are *relative* to the ambient speed and are evaluated on a list of (upstream,
downstream) pairs, each at a set of points on the downstream rotor; the farm core owns the
time delays that make the wake dynamic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WakeParams:
    """Gaussian wake, added-turbulence and rotor-averaging parameters."""

    alpha: float = 0.58
    beta: float = 0.077
    ka: float = 0.38
    kb: float = 0.004
    ti_initial: float = 0.1
    ti_constant: float = 0.5
    ti_ai: float = 0.8
    ti_downstream: float = -0.32
    overlap_threshold_m_s: float = 0.05  # FLORIS: a rotor point is "in the wake" above this deficit
    rotor_grid: str = "floris"  # "floris": FLORIS's 3 x 3 TurbineGrid; "disk": equal-area rings
    rotor_rings: int = 2  # for "disk"
    rotor_points_per_ring: int = 6  # for "disk"

    def __post_init__(self) -> None:
        if not (0.0 <= self.wake_turbulence_gain <= 2.0):
            raise ValueError(f"wake_turbulence_gain: must lie in [0, 2], got {self.wake_turbulence_gain}")
        if self.rotor_grid not in ("floris", "disk"):
            raise ValueError(f"rotor_grid: must be 'floris' or 'disk', got {self.rotor_grid!r}")
    lateral_cutoff_sigmas: float = 4.0  # pairs farther apart laterally are dropped (deficit < 1e-3)
    cutoff_added_turbulence: float = 0.15  # bound on Crespo-Hernandez added TI, for that cut-off only
    advection_factor: float = 1.0  # wake advection speed as a fraction of the ambient mean speed
    # Wake-generated turbulence seen by a downstream rotor: a seeded Kaimal series per rotor
    # whose std is gain * U * TI_added (TI_added = sqrt(TI^2 - TI0^2) from Crespo-Hernandez);
    # gain is the rotor-effective share of that point turbulence (rotor averaging removes
    # the rest). 0 switches it off. See the README, "Where the simulator departs from LES".
    wake_turbulence_gain: float = 0.5
    wake_turbulence_length_m: float = 340.2  # Kaimal length scale, IEC 61400-1 at hub > 60 m


def rotor_points(p: WakeParams, radius_m: float) -> np.ndarray:
    """Points on a rotor where the wake is sampled, shape (P, 2) of (lateral, vertical) offsets.

    ``"floris"``: FLORIS v4's default ``TurbineGrid`` (grid_resolution 3, radius_ratio 0.5),
    a 3 x 3 square grid at 0 and +-R/2. It weights the rotor centre, where deficits are
    largest, so it gives stronger rotor-averaged deficits than a true disk average; the
    Gaussian model's coefficients were validated against LES with this sampling, which is
    why it is the default. ``"disk"``: equal-area rings, ring k of K at radius
    R sqrt((k + 1/2) / K), a quadrature of the true disk average.
    """
    if p.rotor_grid == "floris":
        g = np.array([-0.5, 0.0, 0.5]) * radius_m
        return np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    return _disk_points(radius_m, p.rotor_rings, p.rotor_points_per_ring)


def _disk_points(radius_m: float, rings: int, per_ring: int) -> np.ndarray:
    radii = radius_m * np.sqrt((np.arange(rings) + 0.5) / rings)
    angles = 2.0 * np.pi * (np.arange(per_ring) + 0.5 * (np.arange(rings)[:, None] % 2)) / per_ring
    r = np.broadcast_to(radii[:, None], angles.shape)
    return np.stack([(r * np.cos(angles)).ravel(), (r * np.sin(angles)).ravel()], axis=-1)


def wake_sigma_m(
    p: WakeParams, ct: np.ndarray, ti: np.ndarray, dx_m: np.ndarray, diameter_m: float
) -> np.ndarray:
    """Wake width (standard deviation, m) at a streamwise distance dx behind the rotor."""
    ct = np.clip(ct, 1e-4, 0.9999)
    sq = np.sqrt(1.0 - ct)
    u_r_over_u = ct / (2.0 * (1.0 - sq))
    sigma0 = 0.5 * diameter_m * np.sqrt(u_r_over_u / (1.0 + sq))
    x0 = diameter_m * (1.0 + sq) / (np.sqrt(2.0) * (4.0 * p.alpha * ti + 2.0 * p.beta * (1.0 - sq)))
    ramp_up = np.clip(dx_m / x0, 0.0, 1.0)
    near = (1.0 - ramp_up) * 0.501 * diameter_m * np.sqrt(ct / 2.0) + ramp_up * sigma0
    far = (p.ka * ti + p.kb) * (dx_m - x0) + sigma0
    return np.where(dx_m < x0, near, far)


def gauss_deficit(
    p: WakeParams,
    ct: np.ndarray,
    ti: np.ndarray,
    dx_m: np.ndarray,
    r2_points_m2: np.ndarray,
    diameter_m: float,
) -> np.ndarray:
    """Relative velocity deficit of each pair at each rotor point.

    ``ct``, ``ti`` and ``dx_m`` have shape (K,); ``r2_points_m2`` (K, P) is the squared
    distance of each downstream rotor point from the upstream wake centre line (no yaw, so
    the wake is axisymmetric: sigma_y = sigma_z). Returns (K, P) deficits in [0, 1).
    """
    sigma = wake_sigma_m(p, ct, ti, dx_m, diameter_m)
    ct = np.minimum(np.maximum(ct, 0.0), 0.9999)
    inv_s2 = 1.0 / (sigma * sigma)
    c = 1.0 - np.sqrt(np.maximum(1.0 - (0.125 * diameter_m**2) * ct * inv_s2, 0.0))
    return c[:, None] * np.exp((-0.5 * inv_s2)[:, None] * r2_points_m2)


def added_turbulence(p: WakeParams, ct: np.ndarray, ambient_ti: np.ndarray, dx_m: np.ndarray, diameter_m: float) -> np.ndarray:
    """Crespo-Hernandez wake-added turbulence intensity at dx behind a rotor of thrust Ct."""
    a = 0.5 * (1.0 - np.sqrt(1.0 - np.clip(ct, 0.0, 0.9999)))
    return (
        p.ti_constant
        * a**p.ti_ai
        * ambient_ti**p.ti_initial
        * (np.maximum(dx_m, 1.0) / diameter_m) ** p.ti_downstream
    )


def cutoff_distance_m(p: WakeParams, dx_m: np.ndarray, ambient_ti: np.ndarray, diameter_m: float) -> np.ndarray:
    """Lateral distance beyond which a pair's deficit is negligible, so the pair is dropped.

    An upper bound of the wake width: the far-wake expansion at the largest turbulence a
    rotor can see (ambient plus ``cutoff_added_turbulence``), from the earliest far-wake
    onset (Ct -> 1) and the widest initial width (0.354 D at Ct -> 1). Beyond R plus
    ``lateral_cutoff_sigmas`` of that width the deficit is below exp(-8) of its peak.
    """
    ti_max = np.sqrt(ambient_ti**2 + p.cutoff_added_turbulence**2)
    x0_min = diameter_m / (np.sqrt(2.0) * (4.0 * p.alpha * ti_max + 2.0 * p.beta))
    sigma_max = (p.ka * ti_max + p.kb) * np.maximum(dx_m - x0_min, 0.0) + 0.354 * diameter_m
    return 0.5 * diameter_m + p.lateral_cutoff_sigmas * sigma_max
