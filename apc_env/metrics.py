"""Metrics of active power control, computed from recorded trajectories.

Pure numpy (and the ``rainflow`` package's cycle counting, compiled in
:mod:`apc_env.cycle_count`); no Gymnasium import, so recorded runs can be scored anywhere.

A :class:`Trajectory` holds what an episode recorded at every control step;
:func:`compute_metrics` scores it over an evaluation window (by default from
300 s to the end, the window the paper uses to report its RMS tracking errors,
which skips the start-up transient).

The metrics follow the paper's two criteria, power tracking and thrust force
balance, and add what grid practice scores (PJM's performance score, a
1-minute tracking gate) and what loads engineers count (a rainflow thrust
DEL, pitch travel). :data:`METRICS` is their one registry: each metric is a
function of the evaluation :class:`Window` with its unit, label and table
format, and everything that shows metrics (results JSON, ``results.csv``,
leaderboard and CLI tables, training evaluations, plots) reads it. Adding a
metric is one :func:`metric`-decorated function. ``apc_env.scoring`` builds
the primary score from these.

All values are plain Python floats (or lists of them, or None where a metric
is undefined), so the dict can go straight into the results JSON.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable

import numpy as np

from .core import SimParams

__all__ = [
    "METRICS", "METRIC_KEYS", "SCALAR_METRICS", "TABLE_METRICS", "Metric", "Trajectory", "Window", "compute_metrics",
    "damage_equivalent_load", "metric", "pjm_scores",
]

_RATED_POWER_W = SimParams().turbine.rated_power_w
"""The default turbine's rated power (owned by ``apc_env.core.TurbineParams``)."""

#: Joules per megawatt-hour.
_J_PER_MWH = 3.6e9

#: Absolute tolerance (s) on the window bounds, so that times accumulated in
#: floating point (e.g. 3000 * 0.1 = 299.99999999999994) still fall inside.
_WINDOW_TOL_S = 1e-9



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
    - ``pitch_deg`` (T, N), optional: blade pitch of each turbine, deg (for
      the pitch travel; without it that metric is left out).
    - ``in_service`` (T, N) bool, optional: which turbines are in service; the
      thrust spread is taken over those (a parked rotor is not part of the
      balance). Without it every turbine counts.

    Scalars:

    - ``rated_power_w``: rated power of one turbine, W (NREL 5 MW: 5e6).
    - ``control_dt_s``: control step, s; every sample stands for one step of
      this length (used for the energy and the window duration).
    - ``regulation_base_w``, optional: the regulation midpoint (the farm
      reference without its signal, N P_rated base_fraction), W, for the
      PJM scores; without it the window's mean reference stands in.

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
    rated_power_w: float = _RATED_POWER_W
    pitch_deg: np.ndarray | None = None
    regulation_base_w: float | None = None
    in_service: np.ndarray | None = None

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
        if self.pitch_deg is not None:
            pitch = as_float("pitch_deg")
            if pitch.shape != (n_steps, n_turbines):
                raise ValueError(f"pitch_deg: expected shape (T, N) = ({n_steps}, {n_turbines}), got {pitch.shape}")
            arrays["pitch_deg"] = pitch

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
        if self.in_service is not None:
            on = np.asarray(self.in_service)
            if on.shape != (n_steps, n_turbines):
                raise ValueError(f"in_service: expected shape (T, N) = ({n_steps}, {n_turbines}), got {on.shape}")
            arrays["in_service"] = np.array(on, dtype=bool, copy=True)

        for name, arr in arrays.items():
            if name not in ("saturated", "in_service"):
                _check_finite(name, arr)
        if n_steps > 1 and not (np.diff(time_s) > 0).all():
            raise ValueError("time_s: must be strictly increasing")

        for name, arr in arrays.items():
            arr.setflags(write=False)
            put(name, arr)
        put("control_dt_s", _check_scalar("control_dt_s", self.control_dt_s))
        put("rated_power_w", _check_scalar("rated_power_w", self.rated_power_w))
        if self.regulation_base_w is not None:
            base = float(self.regulation_base_w)
            if not np.isfinite(base):
                raise ValueError(f"regulation_base_w: must be finite, got {self.regulation_base_w!r}")
            put("regulation_base_w", base)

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
    residue: bool = True,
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

    ``residue=False`` drops the half cycles of the residue and keeps the
    closed cycles only (see :data:`METRICS` ``thrust_del_cycles_kn`` for why).

    A constant signal, or one with a single sample, has no cycles: DEL = 0.
    """
    m = _check_scalar("woehler_m", woehler_m)
    f_eq = _check_scalar("f_eq_hz", f_eq_hz)
    duration = _check_scalar("duration_s", duration_s)
    return del_from_cycles(rainflow_cycles(series), duration, m, f_eq, residue)


def rainflow_cycles(series: np.ndarray) -> list[tuple[float, float]]:
    """(range, count) of the ASTM E1049 rainflow cycles of a load signal (``rainflow.extract_cycles``,
    compiled in :mod:`apc_env.cycle_count`): count 1 for a full cycle, 0.5 for a half cycle of the
    residue; none for fewer than two samples."""
    x = np.asarray(series, dtype=float).ravel()
    _check_finite("series", x)
    if x.size < 2:
        return []
    if x.size == 2:
        # rainflow 3.2 returns no cycle for two points; ASTM counts the
        # residue as one half cycle.
        return [(abs(x[1] - x[0]), 0.5)]
    from .cycle_count import cycles  # compiled: the package's cycles, to the bit

    ranges, counts = cycles(x)
    return list(zip(ranges.tolist(), counts.tolist()))


def del_from_cycles(cycles: list[tuple[float, float]], duration_s: float, woehler_m: float, f_eq_hz: float,
                    residue: bool = True) -> float:
    """:func:`damage_equivalent_load` from counted cycles (so that one count serves several DELs)."""
    if not cycles:
        return 0.0
    if not residue:
        cycles = [(rng, count) for rng, count in cycles if count == 1.0]
    damage = float(sum(count * float(rng) ** woehler_m for rng, count in cycles))
    n_eq = duration_s * f_eq_hz
    return float((damage / n_eq) ** (1.0 / woehler_m))


# --------------------------------------------------------------------------- the registry


@dataclass(frozen=True)
class Window:
    """The samples of one trajectory inside the evaluation window, as the metric functions see them."""

    traj: Trajectory
    mask: np.ndarray
    woehler_m: float
    f_eq_hz: float

    @property
    def n(self) -> int:
        return int(self.mask.sum())

    @property
    def duration_s(self) -> float:
        return self.n * self.traj.control_dt_s

    @property
    def farm_rated_w(self) -> float:
        return self.traj.n_turbines * self.traj.rated_power_w

    @property
    def error_w(self) -> np.ndarray:
        return self.traj.farm_reference_w[self.mask] - self.traj.farm_power_w[self.mask]

    @property
    def thrust_kn(self) -> np.ndarray:
        return self.traj.thrust_n[self.mask] / 1e3

    @cached_property
    def thrust_cycles(self) -> list[list[tuple[float, float]]]:
        """Each turbine's rainflow cycles of its thrust (kN), counted once for the three DEL metrics."""
        f = self.thrust_kn
        return [rainflow_cycles(f[:, i]) for i in range(f.shape[1])]

    @cached_property
    def pjm(self) -> dict[str, float | None]:
        """The four PJM scores of this window, computed once (:func:`pjm_scores`)."""
        return pjm_scores(self)

    def samples_per(self, seconds: float) -> int:
        """Control steps in ``seconds`` (at least 1)."""
        return max(1, int(round(seconds / self.traj.control_dt_s)))


MetricValue = float | list[float] | None


@dataclass(frozen=True)
class Metric:
    """One metric: how it is computed, and how tables show it.

    ``fn(window)`` returns a float (or a list of N floats for ``per_turbine``, or None
    where the metric is undefined, e.g. a PJM score on a constant reference).
    ``display_scale`` and ``display_unit`` turn the SI value into the table's unit;
    ``needs`` names optional :class:`Trajectory` fields without which the metric is left out.
    """

    key: str
    label: str
    unit: str
    description: str
    fn: Callable[[Window], MetricValue]
    lower_is_better: bool = True
    display_scale: float = 1.0
    display_unit: str | None = None
    fmt: str = ".3f"
    per_turbine: bool = False
    needs: tuple[str, ...] = ()
    in_tables: bool = True
    in_training: bool = False

    def available(self, traj: Trajectory) -> bool:
        return all(getattr(traj, f) is not None for f in self.needs)

    def display(self, value: float) -> float:
        return value * self.display_scale

    @property
    def header(self) -> str:
        return f"{self.label} ({self.display_unit or self.unit})" if (self.display_unit or self.unit) != "-" else self.label


METRICS: dict[str, Metric] = {}
"""Every metric by key, in table order: the one list that the results JSON, the CSV, the
leaderboard and CLI tables, the training evaluations and the plots read. Adding a metric is
one :func:`metric`-decorated function here."""


def metric(key: str, label: str, unit: str, description: str, **kw: Any) -> Callable[[Callable[[Window], MetricValue]], Callable[[Window], MetricValue]]:
    """Register ``fn`` as the metric ``key`` (see :class:`Metric` for the keywords)."""

    def register(fn: Callable[[Window], MetricValue]) -> Callable[[Window], MetricValue]:
        if key in METRICS:
            raise ValueError(f"metric {key!r} is registered twice")
        METRICS[key] = Metric(key, label, unit, description, fn, **kw)
        return fn

    return register


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


@metric("tracking_rmse_w", "tracking RMSE", "W", "RMS of farm reference minus farm power, the paper's criterion",
        display_scale=1e-3, display_unit="kW", fmt=".2f")
def _tracking_rmse_w(w: Window) -> float:
    return _rms(w.error_w)


@metric("tracking_rmse_pct", "tracking RMSE", "%", "the same in % of the farm's rated power", fmt=".4f")
def _tracking_rmse_pct(w: Window) -> float:
    return 100.0 * _rms(w.error_w) / w.farm_rated_w


@metric("tracking_mae_pct", "tracking MAE", "%", "mean absolute farm error in % of rated power (the score's tracking term)",
        fmt=".4f", in_training=True)
def _tracking_mae_pct(w: Window) -> float:
    return float(100.0 * np.mean(np.abs(w.error_w)) / w.farm_rated_w)


@metric("max_abs_error_w", "max abs error", "W", "largest absolute farm tracking error",
        display_scale=1e-3, display_unit="kW", fmt=".1f")
def _max_abs_error_w(w: Window) -> float:
    return float(np.max(np.abs(w.error_w)))


GATE_WINDOW_S = 60.0
"""Averaging period of the tracking gate: Energinet TR 3.2.5 (v4.1, 2010), section 5.1."""


@metric("tracking_1min_max_pct", "worst 1-min error", "%",
        "largest |60 s moving mean of the farm error| in % of rated power (the tracking gate's quantity)", fmt=".3f")
def _tracking_1min_max_pct(w: Window) -> float:
    e = w.error_w
    k = min(w.samples_per(GATE_WINDOW_S), e.size)
    c = np.concatenate(([0.0], np.cumsum(e)))
    means = (c[k:] - c[:-k]) / k
    return float(100.0 * np.max(np.abs(means)) / w.farm_rated_w)


PJM_SAMPLE_S = 10.0
"""PJM scores signal and response sampled every 10 s (PJM Manual 12, section 4.5.6)."""
PJM_MAX_DELAY_S = 300.0
"""The delay search of PJM's accuracy and delay scores spans 0 to 5 minutes."""


def pjm_scores(w: Window) -> dict[str, float | None]:
    """PJM's regulation performance scores over the window (PJM Manual 12, section 4.5.6).

    Signal and response are the reference and the farm power minus the regulation
    midpoint, sampled every 10 s. For each delay d from 0 to 5 min in 10 s steps,
    ``corr(signal(t), response(t + d))`` is the correlation and ``|d - 5 min| / 5 min``
    the delay score; accuracy and delay are taken at the d that maximises their sum.
    Precision is ``1 - mean|response - signal| / mean|signal|``. Each is clipped to [0, 1]
    and the composite is their mean; PJM qualifies a resource at 0.75. PJM scores hourly
    over a test hour: here the window is the scenario's evaluation window. Undefined (None)
    when the signal is constant over the window.
    """
    t = w.traj
    base = t.regulation_base_w if t.regulation_base_w is not None else float(np.mean(t.farm_reference_w[w.mask]))
    step = w.samples_per(PJM_SAMPLE_S)
    sig = t.farm_reference_w[w.mask][::step] - base
    resp = t.farm_power_w[w.mask][::step] - base
    none = {"pjm_accuracy": None, "pjm_delay": None, "pjm_precision": None, "pjm_composite": None}
    scale = np.mean(np.abs(sig))
    if sig.size < 3 or np.std(sig) <= 1e-9 * w.farm_rated_w or scale <= 0:
        return none
    from .metric_kernels import best_delay  # compiled: best_delay_numpy's loop, to the bit

    max_lag = min(int(PJM_MAX_DELAY_S / PJM_SAMPLE_S), sig.size - 3)
    corr, delay = best_delay(np.ascontiguousarray(sig, dtype=np.float64), np.ascontiguousarray(resp, dtype=np.float64),
                             max_lag, PJM_SAMPLE_S, PJM_MAX_DELAY_S)
    accuracy = float(min(max(corr, 0.0), 1.0))
    delay = float(min(max(delay, 0.0), 1.0))
    precision = float(min(max(1.0 - float(np.mean(np.abs(resp - sig))) / float(scale), 0.0), 1.0))
    return {"pjm_accuracy": accuracy, "pjm_delay": delay, "pjm_precision": precision,
            "pjm_composite": (accuracy + delay + precision) / 3.0}


def best_delay_numpy(sig: np.ndarray, resp: np.ndarray, max_lag: int) -> tuple[float, float]:
    """(correlation, delay score) at the delay of 0 .. ``max_lag`` samples that maximises their sum, in numpy:
    the reference :func:`apc_env.metric_kernels.best_delay` (what :func:`pjm_scores` calls) equals to the bit."""
    best = (-np.inf, 0.0, 0.0)
    for d in range(0, max_lag + 1):
        a, b = sig[: sig.size - d], resp[d:]
        sa, sb = np.std(a), np.std(b)
        corr = float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb)) if sa > 0 and sb > 0 else 0.0
        delay = abs(d * PJM_SAMPLE_S - PJM_MAX_DELAY_S) / PJM_MAX_DELAY_S
        if corr + delay > best[0]:
            best = (corr + delay, corr, delay)
    return best[1], best[2]


for _key, _label, _what in (
    ("pjm_composite", "PJM score", "PJM performance score, the mean of accuracy, delay and precision"),
    ("pjm_accuracy", "PJM accuracy", "PJM accuracy score: correlation of signal and response at the chosen delay"),
    ("pjm_delay", "PJM delay", "PJM delay score: 1 at no delay, 0 at 5 minutes"),
    ("pjm_precision", "PJM precision", "PJM precision score: 1 - mean |response - signal| / mean |signal|"),
):
    metric(_key, _label, "-", _what, lower_is_better=False, fmt=".4f", in_tables=_key == "pjm_composite")(
        lambda w, _k=_key: w.pjm[_k]
    )


@metric("thrust_spread_kn", "thrust spread", "kN",
        "time mean of the std of the in-service turbines' thrust, the paper's balance criterion",
        fmt=".1f", in_training=True)
def _thrust_spread_kn(w: Window) -> float:
    if w.traj.in_service is None:
        return float(np.mean(np.std(w.thrust_kn, axis=1, ddof=0)))
    from .metric_kernels import thrust_spread_kn  # compiled: thrust_spread_numpy, to the bit

    return float(thrust_spread_kn(np.ascontiguousarray(w.traj.thrust_n[w.mask], dtype=np.float64),
                                  np.ascontiguousarray(w.traj.in_service[w.mask], dtype=np.bool_)))


def thrust_spread_numpy(thrust_n: np.ndarray, on: np.ndarray) -> float:
    """The thrust spread (kN) of (T, N) thrusts (N) and in-service flags in numpy: the reference
    :func:`apc_env.metric_kernels.thrust_spread_kn` (what the metric calls) equals to the bit."""
    f = thrust_n / 1e3
    m = np.maximum(on.sum(axis=1), 1)
    mean = np.where(on, f, 0.0).sum(axis=1) / m
    var = np.where(on, (f - mean[:, None]) ** 2, 0.0).sum(axis=1) / m
    return float(np.mean(np.sqrt(var)))


def _dels(w: Window, residue: bool) -> list[float]:
    return [del_from_cycles(c, w.duration_s, w.woehler_m, w.f_eq_hz, residue) for c in w.thrust_cycles]


@metric("thrust_del_kn", "thrust DEL", "kN",
        "thrust damage-equivalent load, turbine mean (rainflow, Woehler m 4, 1 Hz, residue as half cycles)", fmt=".1f",
        in_training=True)
def _thrust_del_kn(w: Window) -> float:
    return float(np.mean(_dels(w, True)))


@metric("thrust_del_kn_per_turbine", "thrust DEL per turbine", "kN", "the same per turbine", per_turbine=True,
        in_tables=False)
def _thrust_del_kn_per_turbine(w: Window) -> list[float]:
    return _dels(w, True)


@metric("thrust_del_cycles_kn", "thrust DEL, closed cycles", "kN",
        "the thrust DEL of the closed rainflow cycles only, without the residue's half cycles (reported beside the "
        "score's load term thrust_del_kn, to separate the slow reference swing from the cycles balancing removes)",
        fmt=".1f")
def _thrust_del_cycles_kn(w: Window) -> float:
    return float(np.mean(_dels(w, False)))


@metric("pitch_travel_deg_s", "pitch travel", "deg/s", "mean blade pitch rate |d theta / dt|, turbine mean (actuator wear)",
        fmt=".3f", needs=("pitch_deg",), in_training=True)
def _pitch_travel_deg_s(w: Window) -> float:
    p = w.traj.pitch_deg[w.mask]
    if p.shape[0] < 2:
        return 0.0
    return float(np.mean(np.sum(np.abs(np.diff(p, axis=0)), axis=0)) / ((p.shape[0] - 1) * w.traj.control_dt_s))


@metric("saturated_fraction", "saturated", "-", "fraction of turbine-steps in saturation", fmt=".3f", in_training=True)
def _saturated_fraction(w: Window) -> float:
    return float(w.traj.saturated[w.mask].mean())


@metric("saturated_fraction_per_turbine", "saturated per turbine", "-", "the same per turbine", per_turbine=True,
        in_tables=False)
def _saturated_fraction_per_turbine(w: Window) -> list[float]:
    return [float(v) for v in w.traj.saturated[w.mask].mean(axis=0)]


@metric("energy_mwh", "energy", "MWh", "farm energy produced in the window", lower_is_better=False, fmt=".3f")
def _energy_mwh(w: Window) -> float:
    return float(np.sum(w.traj.farm_power_w[w.mask]) * w.traj.control_dt_s / _J_PER_MWH)


METRIC_KEYS: tuple[str, ...] = tuple(METRICS)
"""The keys of :data:`METRICS`, in order."""
SCALAR_METRICS: tuple[str, ...] = tuple(k for k, m in METRICS.items() if not m.per_turbine)
"""The metrics that are one number per run (the CSV columns)."""
TABLE_METRICS: tuple[str, ...] = tuple(k for k, m in METRICS.items() if m.in_tables and not m.per_turbine)
TRAINING_METRICS: tuple[str, ...] = tuple(k for k, m in METRICS.items() if m.in_training)
"""The metrics a training run's evaluations.csv records (means over its evaluation episodes)."""
"""The metrics the leaderboard and CLI tables show."""


def compute_metrics(
    traj: Trajectory,
    eval_start_s: float = 300.0,
    eval_end_s: float | None = None,
    *,
    woehler_m: float = 4.0,
    f_eq_hz: float = 1.0,
) -> dict[str, MetricValue]:
    """Score a trajectory over the window ``eval_start_s <= t <= eval_end_s``: every metric of :data:`METRICS`.

    ``eval_end_s=None`` means to the end of the trajectory. The bounds are inclusive, with a
    1e-9 s tolerance for floating-point time stamps. Raises ``ValueError`` if the window
    holds no sample or ``eval_end_s < eval_start_s``. The window's duration is
    ``n_samples * control_dt_s`` (each sample stands for one control step). Metrics whose
    optional inputs the trajectory lacks (``pitch_deg``) are left out. Values are Python
    floats, lists of floats, or None where a metric is undefined, so the dict goes straight
    into the results JSON.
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
    if not mask.any():
        raise ValueError(
            f"eval window: no sample with eval_start_s ({start}) <= t <= eval_end_s ({end}); "
            f"time_s spans [{t[0]}, {t[-1]}]"
        )
    window = Window(traj, mask, _check_scalar("woehler_m", woehler_m), _check_scalar("f_eq_hz", f_eq_hz))
    return {key: m.fn(window) for key, m in METRICS.items() if m.available(traj)}
