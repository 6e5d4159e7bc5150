"""Metrics of active power control, computed from recorded trajectories.

Pure numpy (plus the ``rainflow`` package for cycle counting); no Gymnasium
import, so recorded runs can be scored anywhere.

A :class:`Trajectory` holds what an episode recorded at every control step;
:func:`compute_metrics` scores it over an evaluation window (by default from
300 s to the end, the window the paper uses to report its RMS tracking errors,
which skips the start-up transient).

The metrics (DESIGN.md section 5) follow the two criteria of the paper,
power tracking and thrust force balance, plus saturation, energy and a
fatigue-load measure that goes beyond the paper:

========================================  ======  =============================================
key                                       unit    meaning
========================================  ======  =============================================
``tracking_rmse_w``                       W       RMS of farm reference minus farm power
``tracking_rmse_pct``                     %       the same, in % of the farm's rated power
``max_abs_error_w``                       W       largest absolute farm tracking error
``thrust_spread_kn``                      kN      time mean of the std of thrust across turbines
``saturated_fraction``                    --      fraction of turbine-steps in saturation
``saturated_fraction_per_turbine``        --      the same per turbine (list of N)
``energy_mwh``                            MWh     farm energy produced in the window
``thrust_del_kn``                         kN      thrust damage-equivalent load, turbine mean
``thrust_del_kn_per_turbine``             kN      the same per turbine (list of N)
========================================  ======  =============================================

All values are plain Python floats (or lists of them), so the dict can go
straight into the results JSON (DESIGN.md section 6).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import rainflow

__all__ = ["METRIC_KEYS", "Trajectory", "compute_metrics", "damage_equivalent_load"]

#: Joules per megawatt-hour.
_J_PER_MWH = 3.6e9

#: Absolute tolerance (s) on the window bounds, so that times accumulated in
#: floating point (e.g. 3000 * 0.1 = 299.99999999999994) still fall inside.
_WINDOW_TOL_S = 1e-9

METRIC_KEYS = (
    "tracking_rmse_w",
    "tracking_rmse_pct",
    "max_abs_error_w",
    "thrust_spread_kn",
    "saturated_fraction",
    "saturated_fraction_per_turbine",
    "energy_mwh",
    "thrust_del_kn",
    "thrust_del_kn_per_turbine",
)


def _check_finite(name: str, arr: np.ndarray) -> None:
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if np.isinf(arr).any():
        raise ValueError(f"{name} contains inf")


def _check_scalar(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive finite float, got {value!r}") from None
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}: expected a positive finite float, got {value!r}")
    return value


@dataclass(frozen=True)
class Trajectory:
    """One recorded episode, T control steps of an N-turbine farm.

    Arrays (converted to read-only float / bool copies on construction):

    - ``time_s`` (T,): simulation time of each step, s, strictly increasing.
    - ``farm_reference_w`` (T,): farm power reference P_ref_farm, W.
    - ``farm_power_w`` (T,): measured farm power P_meas_farm, W.
    - ``thrust_n`` (T, N): rotor thrust force of each turbine, N.
    - ``saturated`` (T, N): whether each turbine is saturated (its demand
      exceeds the available power). Bool, or numbers that are all 0 or 1.
    - ``power_w`` (T, N): measured power of each turbine, W.

    Scalars:

    - ``rated_power_w``: rated power of one turbine, W (NREL 5 MW: 5e6).
    - ``control_dt_s``: control step, s; every sample stands for one step of
      this length (used for the energy and the window duration).

    Invalid input raises ``ValueError`` naming the offending field, e.g.
    ``"thrust_n: expected shape (T, N) = (100, 9), got (100, 8)"`` or
    ``"farm_power_w contains NaN"``. T is taken from ``time_s``; N is the
    number of columns shared by most of the (T, N) arrays.
    """

    time_s: np.ndarray
    farm_reference_w: np.ndarray
    farm_power_w: np.ndarray
    thrust_n: np.ndarray
    saturated: np.ndarray
    power_w: np.ndarray
    control_dt_s: float
    rated_power_w: float = 5e6

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        def as_float(name: str) -> np.ndarray:
            try:
                arr = np.array(getattr(self, name), dtype=float, copy=True)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name}: cannot convert to a float array ({exc})") from None
            return arr

        time_s = as_float("time_s")
        if time_s.ndim != 1 or time_s.shape[0] < 1:
            raise ValueError(f"time_s: expected shape (T,) with T >= 1, got {time_s.shape}")
        n_steps = time_s.shape[0]

        arrays: dict[str, np.ndarray] = {"time_s": time_s}
        for name in ("farm_reference_w", "farm_power_w"):
            arr = as_float(name)
            if arr.shape != (n_steps,):
                raise ValueError(f"{name}: expected shape (T,) = ({n_steps},), got {arr.shape}")
            arrays[name] = arr

        two_d = ("thrust_n", "saturated", "power_w")
        raw = {name: np.asarray(getattr(self, name)) for name in two_d}
        widths = [raw[n].shape[1] for n in two_d if raw[n].ndim == 2]
        n_turbines = Counter(widths).most_common(1)[0][0] if widths else 0
        if n_turbines < 1:
            raise ValueError(
                f"thrust_n: expected shape (T, N) with N >= 1, got {raw['thrust_n'].shape}"
            )
        for name in two_d:
            if raw[name].shape != (n_steps, n_turbines):
                raise ValueError(
                    f"{name}: expected shape (T, N) = ({n_steps}, {n_turbines}), "
                    f"got {raw[name].shape}"
                )

        for name in ("thrust_n", "power_w"):
            arrays[name] = as_float(name)

        sat = raw["saturated"]
        if sat.dtype != bool:
            try:
                sat_f = sat.astype(float)
            except (TypeError, ValueError):
                raise ValueError(f"saturated: expected a bool array, got dtype {sat.dtype}") from None
            _check_finite("saturated", sat_f)
            if not np.isin(sat_f, (0.0, 1.0)).all():
                raise ValueError("saturated: expected bool values (or 0/1), got other numbers")
        arrays["saturated"] = np.array(sat, dtype=bool, copy=True)

        for name, arr in arrays.items():
            if name != "saturated":
                _check_finite(name, arr)
        if n_steps > 1 and not (np.diff(time_s) > 0).all():
            raise ValueError("time_s: must be strictly increasing")

        for name, arr in arrays.items():
            arr.setflags(write=False)
            put(name, arr)
        put("control_dt_s", _check_scalar("control_dt_s", self.control_dt_s))
        put("rated_power_w", _check_scalar("rated_power_w", self.rated_power_w))

    @property
    def n_steps(self) -> int:
        """Number of recorded control steps T."""
        return int(self.time_s.shape[0])

    @property
    def n_turbines(self) -> int:
        """Number of turbines N."""
        return int(self.thrust_n.shape[1])


def damage_equivalent_load(
    series: np.ndarray,
    duration_s: float,
    *,
    woehler_m: float = 4.0,
    f_eq_hz: float = 1.0,
) -> float:
    """Damage-equivalent load of one load signal, in the unit of ``series``.

    ``DEL = (sum_i n_i * S_i**m / N_eq) ** (1 / m)`` with ``S_i`` the ranges
    and ``n_i`` the counts (1 for a full cycle, 0.5 for a half cycle of the
    residue) from ASTM E1049 rainflow counting (``rainflow.extract_cycles``),
    and ``N_eq = duration_s * f_eq_hz`` equivalent cycles. The DEL is the
    range of the constant-amplitude load that, cycled at ``f_eq_hz``, would do
    the same Palmgren-Miner damage in ``duration_s`` as the signal.

    Conventions: ``f_eq_hz = 1`` Hz (1 Hz equivalent load, the usual choice
    in wind-turbine load reports, e.g. MLife / IEC 61400-1 practice) and
    Woehler (S-N slope) exponent ``m = 4``, the usual value for welded steel
    towers (IEC 61400-1 practice; Freebury & Musial, 2000, use m = 4 for the
    tower and m = 10 for composite blades).

    A constant signal, or one with a single sample, has no cycles: DEL = 0.
    """
    m = _check_scalar("woehler_m", woehler_m)
    f_eq = _check_scalar("f_eq_hz", f_eq_hz)
    duration = _check_scalar("duration_s", duration_s)
    x = np.asarray(series, dtype=float).ravel()
    _check_finite("series", x)
    if x.size < 2:
        return 0.0
    if x.size == 2:
        # rainflow 3.2 returns no cycle for two points; ASTM counts the
        # residue as one half cycle.
        cycles = [(abs(x[1] - x[0]), 0.5)]
    else:
        cycles = [(rng, count) for rng, _mean, count, _i0, _i1 in rainflow.extract_cycles(x)]
    damage = float(sum(count * float(rng) ** m for rng, count in cycles))
    n_eq = duration * f_eq
    return float((damage / n_eq) ** (1.0 / m))


def compute_metrics(
    traj: Trajectory,
    eval_start_s: float = 300.0,
    eval_end_s: float | None = None,
    *,
    woehler_m: float = 4.0,
    f_eq_hz: float = 1.0,
) -> dict[str, float | list[float]]:
    """Score a trajectory over the window ``eval_start_s <= t <= eval_end_s``.

    ``eval_end_s=None`` means to the end of the trajectory. The bounds are
    inclusive, with a 1e-9 s tolerance for floating-point time stamps. Raises
    ``ValueError`` if the window holds no sample or ``eval_end_s <
    eval_start_s``. The window's duration is ``n_samples * control_dt_s``
    (each sample stands for one control step).

    Returns a dict with exactly these keys (Python floats / lists of floats):

    - ``tracking_rmse_w`` (W): ``sqrt(mean((P_ref_farm - P_meas_farm)**2))``,
      the paper's power-tracking criterion.
    - ``tracking_rmse_pct`` (%): ``100 * tracking_rmse_w / (N * rated_power_w)``,
      comparable across farm sizes.
    - ``max_abs_error_w`` (W): ``max |P_ref_farm - P_meas_farm|``, the worst
      excursion (a grid operator's concern that an RMS hides).
    - ``thrust_spread_kn`` (kN): time mean of the standard deviation of the N
      thrust forces at each step, the paper's thrust-balance criterion (its
      thrust control loop drives every thrust to the farm mean). Population
      std (``ddof=0``): the N turbines are the whole farm, not a sample of
      one, and the measure is then 0 (not NaN) for a single turbine.
    - ``saturated_fraction`` (-): fraction of turbine-steps in saturation;
      ``saturated_fraction_per_turbine`` (list of N): the same per turbine.
      Saturation is what the paper's compensation loop fixes and what thrust
      balancing avoids.
    - ``energy_mwh`` (MWh): ``sum(farm_power_w) * control_dt_s / 3.6e9``,
      the energy produced (the cost of derating).
    - ``thrust_del_kn`` (kN): mean over turbines of the thrust
      damage-equivalent load (``thrust_del_kn_per_turbine``, list of N),
      from rainflow counting of the thrust in kN with Woehler exponent
      ``woehler_m`` (default 4, steel tower) and equivalent frequency
      ``f_eq_hz`` (default 1 Hz); see :func:`damage_equivalent_load`. A
      fatigue measure beyond the paper: balancing mean thrust does not by
      itself say anything about thrust cycling.
    """
    if not isinstance(traj, Trajectory):
        raise TypeError(f"traj: expected a Trajectory, got {type(traj).__name__}")
    start = float(eval_start_s)
    end = float(traj.time_s[-1]) if eval_end_s is None else float(eval_end_s)
    if np.isnan(start) or np.isnan(end):
        raise ValueError(f"eval window: bounds must not be NaN, got [{start}, {end}]")
    if eval_end_s is not None and end < start:
        raise ValueError(f"eval window: eval_end_s ({end}) < eval_start_s ({start})")
    t = traj.time_s
    mask = (t >= start - _WINDOW_TOL_S) & (t <= end + _WINDOW_TOL_S)
    n = int(mask.sum())
    if n == 0:
        raise ValueError(
            f"eval window: no sample with eval_start_s ({start}) <= t <= eval_end_s ({end}); "
            f"time_s spans [{t[0]}, {t[-1]}]"
        )

    error_w = traj.farm_reference_w[mask] - traj.farm_power_w[mask]
    rmse_w = float(np.sqrt(np.mean(error_w**2)))
    farm_rated_w = traj.n_turbines * traj.rated_power_w

    thrust_kn = traj.thrust_n[mask] / 1e3
    spread_kn = float(np.mean(np.std(thrust_kn, axis=1, ddof=0)))

    sat = traj.saturated[mask]
    sat_per_turbine = sat.mean(axis=0)

    energy_mwh = float(np.sum(traj.farm_power_w[mask]) * traj.control_dt_s / _J_PER_MWH)

    duration_s = n * traj.control_dt_s
    del_per_turbine = [
        damage_equivalent_load(
            thrust_kn[:, i], duration_s, woehler_m=woehler_m, f_eq_hz=f_eq_hz
        )
        for i in range(traj.n_turbines)
    ]

    return {
        "tracking_rmse_w": rmse_w,
        "tracking_rmse_pct": float(100.0 * rmse_w / farm_rated_w),
        "max_abs_error_w": float(np.max(np.abs(error_w))),
        "thrust_spread_kn": spread_kn,
        "saturated_fraction": float(sat.mean()),
        "saturated_fraction_per_turbine": [float(v) for v in sat_per_turbine],
        "energy_mwh": energy_mwh,
        "thrust_del_kn": float(np.mean(del_per_turbine)),
        "thrust_del_kn_per_turbine": [float(v) for v in del_per_turbine],
    }
