"""Where wakes go: rotor sample points, the (upstream, downstream) pairs and their delays.

A pair (j, i) interacts when rotor i lies more than 1 m downstream of rotor j and within
the model's lateral cut-off. Its deficit at i is that of j's thrust *when the air now
arriving left j*: ``dx / U_adv`` earlier, read from the wake history at the wake ticks.

Wind direction that changes within an episode (frozen-turbulence, straight-wake
approximation): the wake reaching rotor i was emitted ``dx_e / U_adv`` earlier, and its
axis is the direction at that emission time; ``dx_e`` is measured along that axis, so the
emission time is found by one fixed-point step from the direction at arrival. A direction
step therefore moves a wake off a rotor, and onto another, only after the advection delay.
The wake is straight along the delayed direction from j to i: FLORIDyn's observation points
(Becker et al. 2022), which follow the curved path, do better.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def rotor_points(p, radius_m: float) -> np.ndarray:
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
    radii = radius_m * np.sqrt((np.arange(p.rotor_rings) + 0.5) / p.rotor_rings)
    per = p.rotor_points_per_ring
    angles = 2.0 * np.pi * (np.arange(per) + 0.5 * (np.arange(p.rotor_rings)[:, None] % 2)) / per
    r = np.broadcast_to(radii[:, None], angles.shape)
    return np.stack([(r * np.cos(angles)).ravel(), (r * np.sin(angles)).ravel()], axis=-1)


def point_classes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotor points grouped by the deficit they see, as (members, starts): class c is
    ``members[starts[c]:starts[c + 1]]``, its first member the one the deficit is computed at.

    A wake's axis moves only sideways (no yaw, no veer), so two points with the same lateral
    offset and vertical offsets of equal square (the floris grid's +-R/2 rows) are at the same
    squared distance r^2 from every wake centre, to the bit: the compiled wake tick evaluates
    each pair's exp once per class (6 of the floris grid's 9 points) and gives every member the
    same value, so the sums are those of point-by-point evaluation."""
    keys: dict[tuple[float, float], list[int]] = {}
    for p, (lateral, vertical) in enumerate(np.asarray(points, dtype=float)):
        keys.setdefault((float(lateral), float(vertical * vertical)), []).append(p)
    members = np.array([p for group in keys.values() for p in group], dtype=np.int64)
    starts = np.cumsum([0] + [len(group) for group in keys.values()]).astype(np.int64)
    return members, starts


def lag_ticks(dx_m, u_adv_m_s, wake_dt_s: float):
    """Advection delay of a pair in wake ticks, minus the one-tick look-ahead (>= 0)."""
    return np.maximum(dx_m / u_adv_m_s / wake_dt_s - 1.0, 0.0)


@dataclass
class WakeGeometry:
    """The (upstream j, downstream i) pairs that can interact, flattened over the batch."""

    farm: np.ndarray  # (K,) farm index b
    up: np.ndarray  # (K,) flat index b * N + j
    down: np.ndarray  # (K,) flat index b * N + i
    dx_m: np.ndarray  # (K,)
    r2_points_m2: np.ndarray  # (K, P) squared distance of each downstream rotor point from the wake axis
    lag_ticks: np.ndarray  # (K,) advection delay in wake ticks, minus the one-tick look-ahead
    lag_whole: np.ndarray = field(init=False)  # (K,) whole ticks of the lag
    lag_frac: np.ndarray = field(init=False)  # (K,) fraction of a tick
    waked: np.ndarray = field(init=False)  # (G,) flat index of each downstream rotor with pairs
    group_start: np.ndarray = field(init=False)  # (G,) first pair of each, pairs sorted by ``down``

    def __post_init__(self) -> None:
        self.lag_whole = np.floor(self.lag_ticks).astype(np.intp)
        self.lag_frac = self.lag_ticks - self.lag_whole
        if np.any(np.diff(self.down) < 0):
            raise ValueError("WakeGeometry: pairs must be sorted by downstream rotor")
        self.waked, self.group_start = np.unique(self.down, return_index=True)

    def subset(self, sel: np.ndarray) -> "WakeGeometry":
        return WakeGeometry(self.farm[sel], self.up[sel], self.down[sel], self.dx_m[sel],
                            self.r2_points_m2[sel], self.lag_ticks[sel])


def merge_geometries(a: WakeGeometry, b: WakeGeometry) -> WakeGeometry:
    """The pairs of two geometries of different farms, sorted by downstream rotor (a stable sort: each
    rotor's pairs keep their order, so its sums are the same additions as in its own geometry)."""
    order = np.argsort(np.concatenate([a.down, b.down]), kind="stable")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(a, name), getattr(b, name)])[order]

    return WakeGeometry(cat("farm"), cat("up"), cat("down"), cat("dx_m"), cat("r2_points_m2"), cat("lag_ticks"))


def pairs_from_offsets(model, consts, dx, dy, candidates, n_turbines, u_adv, ti0, points, wake_dt_s, diameter_m):
    """The interacting pairs among ``candidates`` (b, j, i) (index arrays: farm, upstream and downstream
    rotor) with streamwise/crosswind offsets ``dx``, ``dy``.

    Candidates must come sorted by farm, then downstream rotor, then upstream rotor.
    """
    b, j, i = candidates
    keep = (dx > 1.0) & (np.abs(dy) < model.lateral_cutoff_m(consts, dx, ti0, diameter_m))
    b, j, i, dx, dy, u = b[keep], j[keep], i[keep], dx[keep], dy[keep], u_adv[keep]
    return WakeGeometry(
        farm=b,
        up=b * n_turbines + j,
        down=b * n_turbines + i,
        dx_m=dx,
        r2_points_m2=(dy[:, None] + points[None, :, 0]) ** 2 + points[None, :, 1] ** 2,
        lag_ticks=lag_ticks(dx, u, wake_dt_s),
    )


def static_geometry(model, consts, stream_m, cross_m, u_adv, ti0, points, wake_dt_s, diameter_m) -> WakeGeometry:
    """Pairs of farms whose wind direction is fixed: (B, N) streamwise and crosswind positions."""
    dx = stream_m[:, None, :] - stream_m[:, :, None]  # [b, j, i]: i downstream of j
    dy = cross_m[:, None, :] - cross_m[:, :, None]
    bsz, nt = stream_m.shape
    b, i, j = (a.ravel() for a in np.meshgrid(np.arange(bsz), np.arange(nt), np.arange(nt), indexing="ij"))
    return pairs_from_offsets(model, consts, dx[b, j, i], dy[b, j, i], (b, j, i), nt, u_adv[b],
                              ti0[b], points, wake_dt_s, diameter_m)


def history_length(max_lag_ticks: float, min_history: int = 0) -> int:
    """Ring buffer length for the longest lag: its whole ticks, the interpolation partner, margin."""
    return max(int(np.ceil(max_lag_ticks)) + 3, min_history)


def candidate_pairs(n_farms: int, n_turbines: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All ordered pairs (b, j, i), j != i, sorted by farm, downstream rotor, upstream rotor."""
    b, i, j = (a.ravel() for a in np.meshgrid(np.arange(n_farms), np.arange(n_turbines), np.arange(n_turbines), indexing="ij"))
    off = j != i
    return b[off], j[off], i[off]
