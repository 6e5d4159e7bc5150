"""Scenarios: the farm, the wind, the grid reference and the clocks of an episode.

A scenario is a YAML file in ``configs/scenarios/`` loaded strictly into
frozen dataclasses (``Scenario`` holding ``Layout``, ``Wind``, ``Reference``
and, for training scenarios, ``Randomization``).  Strict means: an unknown
key, a missing key, a duplicate key, a wrong type, NaN or inf, or a value out
of range raises ``ValueError`` whose message names the scenario and the
dotted field, e.g. ``scenario 'x': wind.wind_speed_m_s: must be within
[3, 25] m/s (...), got 40``.  YAML is parsed by :mod:`apc_env.strict` (a ``yaml.SafeLoader``
subclass that only adds the duplicate-key check); nothing is evaluated. The checks are the
package's one loader, :mod:`apc_env.loader`: each field's type hint and its ``rule`` (range,
unit, why, allowed names) say what it takes, beside the field; each value is checked once,
when its object is made (from a file, by an override, or in Python).

File format, version 1 (all keys required unless marked optional)::

    version: 1                      # file format version
    name: paper_12.75               # must equal the file name for shipped files
    group: reproduction             # optional: reproduction | train | validation | test
    tier: ccl_saturates             # optional: easy | ccl_saturates | tcl_saturates | field
    description: text
    layout:                         # either rows + cols + spacing_d ...
      rows: 3                       #   turbine i in row i // cols, column i % cols
      cols: 3
      spacing_d: 5.0                #   rotor diameters (D = 126 m), rows and columns
      # turbine_xy_m: [[0, 0], [630, 0]]   # ... or explicit x (east), y (north) in m
    wind:
      wind_speed_m_s: 12.75         # mean hub-height speed, [3, 25]
      wind_direction_deg: 270.0     # meteorological: 270 = from the west, [0, 360)
      turbulence_intensity: 0.08    # ambient TI, fraction, [0, 0.5]: wake expansion
      fluctuation_intensity: 0.0    # std of longitudinal fluctuations / mean, 0 = off
      direction_change_deg: 15.0    # optional: the wind turns by this much (deg, 0 = never) ...
      direction_change_start_s: 300 #   ... linearly from this time ...
      direction_change_duration_s: 120  # ... over this long (default 60 s)
    outage: {turbine: 4, time_s: 300.0}   # optional: a turbine trips (0 s: out all along)
    measurement:                    # optional: what the farm controller receives, and when
      setpoint_period_s: 4.0        #   set points every T s, held (0 = every control step)
      scada_delay_s: 1.0            #   turbine measurements this old in the observation
      scada_noise: 0.02             #   relative noise on turbine power, thrust, wind, available
    reference:
      initial_fraction: 0.5         # farm derate before the signal, of N P_rated
      signal_start_s: 300.0
      base_fraction: 0.5            # P_ref = N P_rated (base + amplitude r(t - start))
      amplitude_fraction: 0.2
      signal: {kind: agc, offset_s: 0.0}   # a spec for apc_env.signals.make_signal
    episode_s: 1000.0
    eval_start_s: 300.0             # metrics over [eval_start_s, episode_s)
    control_dt_s: 0.1
    randomize:                      # optional; each entry optional: [low, high]
      wind_speed_m_s: [10.0, 16.0]  #   also wind_direction_deg, turbulence_intensity,
      base_fraction: [0.4, 0.6]     #   fluctuation_intensity, amplitude_fraction,
                                    #   direction_change_deg, direction_change_start_s,
                                    #   outage_time_s (with outage_turbines: [0, 1, ...])
      signal:                       #   a new signal per draw
        kinds: [agc, synthetic]
        agc_offset_s: [0.0, 700.0]          # needed if kinds has agc
        synthetic_styles: [fast, slow]      # needed if kinds has synthetic
        synthetic_seed: [0, 999999]         # integers, both ends included

With a ``randomize`` block the concrete values are the nominal scenario and
``Scenario.draw(rng)`` replaces the randomised ones by uniform draws.

Where the shipped files are found (``scenarios_dir``): first
``apc_env/_configs/scenarios`` inside the installed package, which is where a
wheel puts them (pyproject.toml maps the repository's top-level ``configs/``
into the package as ``apc_env._configs``); otherwise ``configs/scenarios``
beside the package, which is the source checkout, also under ``pip install
-e .``.  The top-level ``configs/scenarios`` is the single source of truth.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from apc_env.core import SimParams
from apc_env.core.farm import CONDITION_OPEN_ABOVE, CONDITION_RANGES
from apc_env.loader import FieldError, Range, Rule, check_fields, checked, convert, field_rule, load, rule, shown, under
from apc_env.safeio import UnsafeFileError, check_path_text, excerpt
from apc_env.strict import read_yaml
from apc_env.signals import AGC_RECORD_S, SYNTHETIC_BANDS_HZ, AgcSignal, Signal, SyntheticSignal, make_signal

__all__ = [
    "FORMAT_VERSION",
    "GROUPS",
    "SUITE_ID",
    "TIERS",
    "OVERRIDE_KEYS",
    "RATED_POWER_W",
    "ROTOR_DIAMETER_M",
    "WIND_SPEED_RANGE_M_S",
    "Layout",
    "Measurement",
    "Outage",
    "Randomization",
    "Reference",
    "Scenario",
    "SignalRandomization",
    "UnknownOverrideError",
    "Wind",
    "list_scenarios",
    "load_scenario",
    "scenarios_dir",
]

FORMAT_VERSION = 1
"""The scenario file format version this module reads."""
SUITE_ID = "apc-suite-1"
"""The version of the shipped scenario suite (tiers, validation and test sets): recorded with
every result, and bumped whenever a shipped scenario changes what it simulates."""
TIERS: tuple[str, ...] = ("easy", "ccl_saturates", "tcl_saturates", "field")
"""Difficulty tiers, easiest first (see ``docs/scenarios.md``)."""
GROUPS: tuple[str, ...] = ("reproduction", "train", "validation", "test")
"""What a scenario is for: the paper's reproduction, training, validation (design, tuning,
learning curves) or the held-out test set (run once per reported result)."""
ROTOR_DIAMETER_M = SimParams().turbine.rotor_diameter_m
"""The turbine's rotor diameter (NREL 5 MW: 126 m, owned by ``apc_env.core.TurbineParams``); the unit of ``spacing_d``."""
RATED_POWER_W = SimParams().turbine.rated_power_w
"""The turbine's rated electrical power (owned by ``apc_env.core.TurbineParams``)."""
WIND_SPEED_RANGE_M_S = CONDITION_RANGES["wind_speed_m_s"]
"""Cut-in to cut-out, and the range of the Cp/Ct table."""


# --------------------------------------------------------------------------- checks


class UnknownOverrideError(TypeError, ValueError):
    """An unknown keyword override: Python's error for an unexpected keyword and ours for bad input.

    A ``TypeError`` whose text says "unexpected keyword argument", as Python's own is, so that
    clients probing optional keywords fall back (TorchRL's ``GymEnv`` passes ``frameskip`` and
    drops it on exactly that), and a ``ValueError`` like every other bad input here.
    """


def _check_version(value: Any) -> None:
    """The file format version must be the one this module reads."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise FieldError("version", f"must be an integer, got {type(value).__name__} {shown(value)}")
    if value != FORMAT_VERSION:
        raise FieldError("version", f"unsupported file format version {shown(value)} (supported: {FORMAT_VERSION})")


def _whole_steps(key: str, duration_s: float, dt_s: float) -> int:
    """``duration_s / dt_s`` as an int, if it is whole (to 1e-6 of a step)."""
    steps = duration_s / dt_s
    if abs(steps - round(steps)) > 1e-6:
        raise FieldError(key, f"must be a whole number of control steps of {dt_s:g} s, got {duration_s:g}")
    return round(steps)


def _condition(key: str, unit: str, why: str) -> Range:
    """The core's range of an ambient condition (``apc_env.core.farm.CONDITION_RANGES``, the one owner)."""
    lo, hi = CONDITION_RANGES[key]
    return Range(lo, hi, unit, why, hi_open=key in CONDITION_OPEN_ABOVE)


_POSITIVE_S = Range(0.0, unit="s", lo_open=True)
_NON_NEGATIVE_S = Range(0.0, unit="s")
_FRACTION_OF_RATED = Range(0.0, 1.0, why="a fraction of N P_rated")


def _xy(value: Any, **_context: Any) -> tuple[tuple[float, float], ...]:
    """Explicit turbine positions as a tuple of (x, y): shape (N, 2), finite, distinct."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) == 0:
        raise FieldError("", f"must be a non-empty list of [x, y] pairs, got {shown(value)}")
    points = []
    for i, point in enumerate(value):
        if isinstance(point, (str, bytes)) or not isinstance(point, Sequence) or len(point) != 2:
            raise FieldError(f"[{i}]", f"must be an [x, y] pair, got {shown(point)}")
        points.append(tuple(convert(p, float, Rule(), f"[{i}][{j}]") for j, p in enumerate(point)))
    xy = np.array(points)
    dist = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    same = np.argwhere(np.triu(dist < 1e-6, k=1))
    if same.size:
        i, j = same[0]
        raise FieldError("", f"turbines {i} and {j} are at the same point {points[i]}")
    return tuple(points)


def _signal(value: Any, base_dir: Path | None = None) -> Signal:
    """A signal from its spec (``apc_env.signals.make_signal``; a csv path relative to the scenario file's folder)."""
    return make_signal(value, base_dir=base_dir)


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
@checked
class Layout:
    """Turbine positions: a rows x cols grid, or explicit coordinates.

    Grid: ``rows``, ``cols`` and ``spacing_d`` (rotor diameters, the same
    along rows and columns); turbine i sits in row i // cols at x = row
    spacing D and in column i % cols at y = col spacing D, so that row 0 is
    upstream for wind from 270 deg (x points east, y north).  Explicit:
    ``turbine_xy_m``, a list of [x, y] in metres, in turbine order.  Exactly
    one of the two forms.
    """

    rows: int | None = rule(None, range=Range(1))
    cols: int | None = rule(None, range=Range(1))
    spacing_d: float | None = rule(None, range=Range(0.0, unit="rotor diameters", lo_open=True))
    turbine_xy_m: tuple[tuple[float, float], ...] | None = rule(None, parse=_xy)
    rotor_diameter_m: ClassVar[float] = ROTOR_DIAMETER_M
    GRID_KEYS: ClassVar[tuple[str, ...]] = ("rows", "cols", "spacing_d")

    def _check(self) -> None:
        grid = [k for k in self.GRID_KEYS if getattr(self, k) is not None]
        if self.turbine_xy_m is not None:
            if grid:
                raise FieldError(grid[0], "give either rows, cols and spacing_d or turbine_xy_m, not both")
            return
        for key in self.GRID_KEYS:
            if getattr(self, key) is None:
                raise FieldError(key, "missing key (give rows, cols and spacing_d, or turbine_xy_m)")

    @property
    def is_grid(self) -> bool:
        """True for a rows x cols layout."""
        return self.turbine_xy_m is None

    @property
    def n_turbines(self) -> int:
        """Number of turbines."""
        if self.turbine_xy_m is not None:
            return len(self.turbine_xy_m)
        return int(self.rows) * int(self.cols)  # type: ignore[arg-type]

    def xy_m(self) -> np.ndarray:
        """Turbine positions, shape (N, 2), columns x (east) and y (north), metres."""
        if self.turbine_xy_m is not None:
            return np.array(self.turbine_xy_m, dtype=float)
        i = np.arange(self.n_turbines)
        step = float(self.spacing_d) * self.rotor_diameter_m  # type: ignore[arg-type]
        return np.column_stack([(i // self.cols) * step, (i % self.cols) * step]).astype(float)

    def to_dict(self) -> dict[str, Any]:
        """The ``layout`` block of a scenario file."""
        if self.turbine_xy_m is not None:
            return {"turbine_xy_m": [list(p) for p in self.turbine_xy_m]}
        return {"rows": self.rows, "cols": self.cols, "spacing_d": self.spacing_d}

    @classmethod
    def from_dict(cls, data: Any) -> Layout:
        """Read a ``layout`` block strictly."""
        return load(cls, data)


@dataclass(frozen=True)
@checked
class Wind:
    """Ambient wind at hub height.

    ``turbulence_intensity`` is the ambient intensity that sets the wake
    expansion in the wake model; ``fluctuation_intensity`` the standard
    deviation of seeded longitudinal fluctuations (Kaimal spectrum) over the
    mean speed, 0 for a steady inflow.  The seed comes from the env's reset.
    ``wind_direction_deg`` is where the wind comes from at the start, in [0, 360)
    (the core's range); a turn may carry it past north (350 to 370: no wrap).
    """

    wind_speed_m_s: float = rule(range=_condition("wind_speed_m_s", "m/s", "the Cp/Ct table and the operating range"))
    wind_direction_deg: float = rule(range=_condition("wind_direction_deg", "deg", "270 = from the west"))
    turbulence_intensity: float = rule(range=_condition("turbulence_intensity", "", "a fraction, not a percentage"))
    fluctuation_intensity: float = rule(range=_condition("fluctuation_intensity", "", "a fraction; 0 disables"))
    direction_change_deg: float = rule(0.0, range=Range(-90.0, 90.0, "deg", "a turn of the wind"))
    direction_change_start_s: float = rule(0.0, range=_NON_NEGATIVE_S)
    direction_change_duration_s: float = rule(60.0, range=_POSITIVE_S)

    REQUIRED: ClassVar[tuple[str, ...]] = (
        "wind_speed_m_s", "wind_direction_deg", "turbulence_intensity", "fluctuation_intensity",
    )
    OPTIONAL: ClassVar[tuple[str, ...]] = ("direction_change_deg", "direction_change_start_s", "direction_change_duration_s")

    @property
    def turns(self) -> bool:
        """True if the wind direction changes within the episode."""
        return self.direction_change_deg != 0.0

    def direction_profile(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Breakpoints (times s, directions deg) of the direction: a linear turn, constant before and after."""
        t0, d0 = self.direction_change_start_s, self.wind_direction_deg
        return (0.0, t0, t0 + self.direction_change_duration_s), (d0, d0, d0 + self.direction_change_deg)

    def to_dict(self) -> dict[str, Any]:
        """The ``wind`` block of a scenario file (the turn only when there is one)."""
        keys = self.REQUIRED + (self.OPTIONAL if self.turns else ())
        return {k: getattr(self, k) for k in keys}

    @classmethod
    def from_dict(cls, data: Any) -> Wind:
        """Read a ``wind`` block strictly."""
        return load(cls, data)


@dataclass(frozen=True)
@checked
class Outage:
    """One turbine goes out of service (its breaker opens) at ``time_s`` and stays out.

    The farm controller is told: the observation's ``in_service`` flag drops at the trip,
    as a real plant controller receives each turbine's availability.
    """

    turbine: int = rule(range=Range(0))
    time_s: float = rule(range=Range(0.0, unit="s", why="0: out for the whole episode"))

    def to_dict(self) -> dict[str, Any]:
        return {"turbine": self.turbine, "time_s": self.time_s}

    @classmethod
    def from_dict(cls, data: Any) -> Outage:
        return load(cls, data)


@dataclass(frozen=True)
@checked
class Measurement:
    """What the farm controller receives, and when: set points and SCADA measurements.

    - ``setpoint_period_s``: the grid operator's set point arrives every T s (AGC cycles of
      2 to 4 s) and is held in between; 0 means every control step. The farm is scored
      against the set point it received, which its observation holds one step ahead.
    - ``scada_delay_s``: the turbines' measurements in the observation (power, demand,
      thrust, rotor speed, pitch, wind estimate, available power, saturation) are this old;
      the farm power is measured at the point of connection and is not delayed.
    - ``scada_noise``: relative standard deviation of Gaussian noise on the turbines' power,
      thrust, wind estimate and available power (seeded from the episode's seed); rotor speed
      and pitch come from encoders and the farm power from the meter at the point of
      connection: exact.
    Only the observation changes; the physics and the recorded info stay exact.
    """

    setpoint_period_s: float = rule(0.0, range=Range(0.0, 60.0, "s"))
    scada_delay_s: float = rule(0.0, range=Range(0.0, 60.0, "s"))
    scada_noise: float = rule(0.0, range=Range(0.0, 0.5, why="a relative std"))

    KEYS: ClassVar[tuple[str, ...]] = ("setpoint_period_s", "scada_delay_s", "scada_noise")

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.KEYS}

    @classmethod
    def from_dict(cls, data: Any) -> Measurement:
        return load(cls, data)


@dataclass(frozen=True)
@checked
class Reference:
    """The farm power reference the grid operator asks for.

    P_ref(t) = N P_rated initial_fraction before ``signal_start_s``, then
    N P_rated (base_fraction + amplitude_fraction r(t - signal_start_s)),
    clipped to [0, N P_rated].  ``signal`` is a signal object, made from the
    file's spec by ``apc_env.signals.make_signal``.

    Regulation signals (``agc``, ``synthetic``) are anchored at their first
    value, r(t) - r(0), so that a segment taken from the middle of a record
    does not make the reference jump at ``signal_start_s``: a grid operator
    moves a farm's set point continuously. The paper's AGC record starts at
    r(0) = 0, so the paper scenarios are unchanged.
    """

    initial_fraction: float = rule(range=_FRACTION_OF_RATED)
    signal_start_s: float = rule(range=_NON_NEGATIVE_S)
    base_fraction: float = rule(range=_FRACTION_OF_RATED)
    amplitude_fraction: float = rule(range=_FRACTION_OF_RATED)
    signal: Signal = rule(parse=_signal)

    KEYS: ClassVar[tuple[str, ...]] = (
        "initial_fraction",
        "signal_start_s",
        "base_fraction",
        "amplitude_fraction",
        "signal",
    )

    def farm_w(self, t_s: ArrayLike, n_turbines: int, rated_power_w: float = RATED_POWER_W) -> np.ndarray:
        """P_ref at times ``t_s`` (s since the episode start), watts.

        The result has the shape of ``t_s`` (a numpy float for a scalar).
        """
        t = np.asarray(t_s, dtype=float)
        total = n_turbines * rated_power_w
        r = self.signal.value(t - self.signal_start_s)
        if isinstance(self.signal, (AgcSignal, SyntheticSignal)):
            r = r - self.signal.value(np.zeros(()))
        fraction = np.where(
            t < self.signal_start_s, self.initial_fraction, self.base_fraction + self.amplitude_fraction * r
        )
        return (total * np.clip(fraction, 0.0, 1.0))[()]

    def to_dict(self) -> dict[str, Any]:
        """The ``reference`` block of a scenario file."""
        out = {k: getattr(self, k) for k in self.KEYS if k != "signal"}
        return {**out, "signal": self.signal.to_spec()}

    @classmethod
    def from_dict(cls, data: Any, base_dir: Path | None = None) -> Reference:
        """Read a ``reference`` block strictly; a csv signal's path is relative to ``base_dir``."""
        return load(cls, data, base_dir=base_dir)


# --------------------------------------------------------------------------- randomisation


_SIGNAL_KINDS = ("agc", "synthetic")
"""The signal kinds a draw may take."""


@dataclass(frozen=True)
@checked
class SignalRandomization:
    """A new reference signal per draw: a kind from ``kinds``, then its parameters.

    ``agc``: ``offset_s`` uniform in ``agc_offset_s``.  ``synthetic``: a style
    from ``synthetic_styles`` and an integer seed uniform in ``synthetic_seed``
    (both ends included).  Every draw takes the same random numbers whatever
    kind comes out, so draws stay aligned across kinds.
    """

    kinds: tuple[str, ...] = rule(choices=_SIGNAL_KINDS)
    agc_offset_s: tuple[float, float] | None = rule(None, range=Range(0.0, AGC_RECORD_S, "s", "the AGC record"))
    synthetic_styles: tuple[str, ...] | None = rule(None, choices=tuple(SYNTHETIC_BANDS_HZ))
    synthetic_seed: tuple[int, int] | None = rule(None, range=Range(0))

    KINDS: ClassVar[tuple[str, ...]] = _SIGNAL_KINDS

    def _check(self) -> None:
        needs = {"agc": ("agc_offset_s",), "synthetic": ("synthetic_styles", "synthetic_seed")}
        for kind, keys in needs.items():
            for key in keys:
                if (kind in self.kinds) != (getattr(self, key) is not None):
                    state = "needed" if kind in self.kinds else "not allowed"
                    raise FieldError(key, f"{state} when kinds is {list(self.kinds)}")

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        """A concrete signal spec."""
        kind = self.kinds[int(rng.integers(len(self.kinds)))]
        offset = float(rng.uniform(*self.agc_offset_s)) if self.agc_offset_s else 0.0
        style = self.synthetic_styles[int(rng.integers(len(self.synthetic_styles)))] if self.synthetic_styles else ""
        seed = int(rng.integers(*self.synthetic_seed, endpoint=True)) if self.synthetic_seed else 0
        if kind == "agc":
            return {"kind": "agc", "offset_s": offset}
        return {"kind": "synthetic", "style": style, "seed": seed}

    def to_dict(self) -> dict[str, Any]:
        """The ``randomize.signal`` block of a scenario file."""
        return {f.name: list(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) is not None}

    @classmethod
    def from_dict(cls, data: Any) -> SignalRandomization:
        """Read a ``randomize.signal`` block strictly."""
        return load(cls, data)


_RANDOM_FIELDS: tuple[tuple[str, str], ...] = (  # (field, section), in draw order
    ("wind_speed_m_s", "wind"),
    ("wind_direction_deg", "wind"),
    ("turbulence_intensity", "wind"),
    ("fluctuation_intensity", "wind"),
    ("base_fraction", "reference"),
    ("amplitude_fraction", "reference"),
    ("direction_change_deg", "wind"),
    ("direction_change_start_s", "wind"),
    ("outage_time_s", "outage"),
)


def _range_of(cls: type, name: str) -> Any:
    """A randomised field: a ``[low, high]`` interval whose ends take the range of ``cls.name`` (its one owner)."""
    return rule(None, range=field_rule(cls, name).range)


@dataclass(frozen=True)
@checked
class Randomization:
    """Ranges [low, high] drawn uniformly by ``Scenario.draw``; None keeps the value.

    Each end of each range must be a valid value of its field (its field's range, checked
    when the block is made).  Wind direction ranges must not wrap past 360.
    """

    wind_speed_m_s: tuple[float, float] | None = _range_of(Wind, "wind_speed_m_s")
    wind_direction_deg: tuple[float, float] | None = _range_of(Wind, "wind_direction_deg")
    turbulence_intensity: tuple[float, float] | None = _range_of(Wind, "turbulence_intensity")
    fluctuation_intensity: tuple[float, float] | None = _range_of(Wind, "fluctuation_intensity")
    base_fraction: tuple[float, float] | None = _range_of(Reference, "base_fraction")
    amplitude_fraction: tuple[float, float] | None = _range_of(Reference, "amplitude_fraction")
    signal: SignalRandomization | None = None
    direction_change_deg: tuple[float, float] | None = _range_of(Wind, "direction_change_deg")
    direction_change_start_s: tuple[float, float] | None = _range_of(Wind, "direction_change_start_s")
    outage_time_s: tuple[float, float] | None = _range_of(Outage, "time_s")
    outage_turbines: tuple[int, ...] | None = rule(None, range=Range(0))

    def _check(self) -> None:
        if (self.outage_time_s is None) != (self.outage_turbines is None):
            raise FieldError("outage_turbines", "give outage_turbines and outage_time_s together")
        if all(getattr(self, f.name) is None for f in fields(self)):
            raise FieldError("", "must randomise at least one field (or leave the block out)")

    def ranges(self) -> Iterator[tuple[str, str, tuple[float, float]]]:
        """``(field, section, (low, high))`` of each randomised number, in draw order."""
        for key, section in _RANDOM_FIELDS:
            bounds = getattr(self, key)
            if bounds is not None:
                yield key, section, bounds

    def to_dict(self) -> dict[str, Any]:
        """The ``randomize`` block of a scenario file."""
        out: dict[str, Any] = {key: list(bounds) for key, _, bounds in self.ranges()}
        if self.signal is not None:
            out["signal"] = self.signal.to_dict()
        if self.outage_turbines is not None:
            out["outage_turbines"] = list(self.outage_turbines)
        return out

    @classmethod
    def from_dict(cls, data: Any) -> Randomization:
        """Read a ``randomize`` block strictly."""
        return load(cls, data)

# --------------------------------------------------------------------------- scenario

_OVERRIDES: dict[str, str] = {  # override keyword -> section ("" = the scenario itself)
    "wind_speed_m_s": "wind",
    "wind_direction_deg": "wind",
    "turbulence_intensity": "wind",
    "fluctuation_intensity": "wind",
    "rows": "layout",
    "cols": "layout",
    "spacing_d": "layout",
    "turbine_xy_m": "layout",
    "initial_fraction": "reference",
    "signal_start_s": "reference",
    "base_fraction": "reference",
    "amplitude_fraction": "reference",
    "signal": "reference",
    "episode_s": "",
    "eval_start_s": "",
    "control_dt_s": "",
}
OVERRIDE_KEYS: tuple[str, ...] = tuple(_OVERRIDES)
"""The keyword overrides that ``load_scenario`` and ``Scenario.with_overrides`` accept."""


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario (see the module docstring for the file format).

    Derived: ``n_turbines``, ``n_steps`` (control steps per episode) and
    ``eval_start_step``.  ``episode_s`` and ``eval_start_s`` must be whole
    numbers of control steps, and the evaluation window non-empty.
    """

    name: str
    description: str
    layout: Layout
    wind: Wind
    reference: Reference
    episode_s: float = rule(range=_POSITIVE_S)
    eval_start_s: float = rule()
    control_dt_s: float = rule(range=_POSITIVE_S)
    version: int = rule(FORMAT_VERSION, required=True)
    randomize: Randomization | None = None
    tier: str | None = rule(None, choices=TIERS)
    group: str | None = rule(None, choices=GROUPS)
    outage: Outage | None = None
    measurement: Measurement = Measurement()

    TOP_KEYS: ClassVar[tuple[str, ...]] = (
        "version",
        "name",
        "description",
        "layout",
        "wind",
        "reference",
        "episode_s",
        "eval_start_s",
        "control_dt_s",
    )
    __checked__: ClassVar[bool] = True
    """Its ``__post_init__`` checks its fields (``apc_env.loader.load`` leaves them to it)."""

    def __post_init__(self) -> None:
        with _named(self.name) if isinstance(self.name, str) else nullcontext():
            _check_version(self.version)  # first: another version has other fields
            check_fields(self)
            self._check()

    def _check(self) -> None:
        """What involves several fields: the clocks, and turbine indices within the farm."""
        if not self.name.strip():
            raise FieldError("name", "must not be empty")
        if not 0.0 <= self.eval_start_s < self.episode_s:
            raise FieldError("eval_start_s", f"must be within [0, episode_s = {self.episode_s:g}) s, got {self.eval_start_s:g}")
        _whole_steps("episode_s", self.episode_s, self.control_dt_s)
        _whole_steps("eval_start_s", self.eval_start_s, self.control_dt_s)
        n = self.n_turbines
        if self.outage is not None and self.outage.turbine >= n:
            raise FieldError("outage.turbine", f"must be < {n} (the farm's turbines), got {self.outage.turbine}")
        for t in (self.randomize.outage_turbines or ()) if self.randomize is not None else ():
            if t >= n:
                raise FieldError("randomize.outage_turbines", f"must be < {n}, got {t}")

    # ---------------------------------------------------------------- derived

    @property
    def n_turbines(self) -> int:
        """Number of turbines."""
        return self.layout.n_turbines

    @property
    def n_steps(self) -> int:
        """Control steps in an episode."""
        return round(self.episode_s / self.control_dt_s)

    @property
    def eval_start_step(self) -> int:
        """Index of the first control step in the evaluation window."""
        return round(self.eval_start_s / self.control_dt_s)

    @property
    def is_random(self) -> bool:
        """True if ``draw`` changes anything."""
        return self.randomize is not None

    def farm_reference_w(
        self, t_s: ArrayLike, n_turbines: int | None = None, rated_power_w: float = RATED_POWER_W
    ) -> np.ndarray:
        """Farm power reference at ``t_s`` (s since the episode start), watts.

        N P_rated initial_fraction before the signal starts, then N P_rated
        (base + amplitude r(t - start)), clipped to [0, N P_rated].
        ``n_turbines`` defaults to the layout's.
        """
        n = self.n_turbines if n_turbines is None else n_turbines
        return self.reference.farm_w(t_s, n, rated_power_w)

    # ---------------------------------------------------------------- variants

    def draw(self, rng: np.random.Generator) -> Scenario:
        """A concrete scenario: each randomised field drawn uniformly from ``rng``.

        The ``randomize`` block is removed from the result; a scenario without
        one is returned as it is.  All randomness comes from ``rng``.
        """
        if self.randomize is None:
            return self
        drawn: dict[str, dict[str, Any]] = {"wind": {}, "reference": {}, "outage": {}}
        for key, section, (lo, hi) in self.randomize.ranges():
            drawn[section][key] = float(rng.uniform(lo, hi))
        if self.randomize.signal is not None:
            drawn["reference"]["signal"] = make_signal(self.randomize.signal.draw(rng))
        outage = self.outage
        if self.randomize.outage_turbines is not None:  # after the other draws: older scenarios draw as before
            turbines = self.randomize.outage_turbines
            outage = Outage(turbines[int(rng.integers(len(turbines)))], drawn["outage"]["outage_time_s"])
        if "base_fraction" in drawn["reference"]:
            # the derate before the signal follows the drawn base: no step at the signal start
            drawn["reference"]["initial_fraction"] = drawn["reference"]["base_fraction"]
        wind = replace(self.wind, **drawn["wind"])
        reference = replace(self.reference, **drawn["reference"])
        return replace(self, wind=wind, reference=reference, randomize=None, outage=outage)

    def with_overrides(self, **overrides: Any) -> Scenario:
        """This scenario with some fields replaced (keywords: ``OVERRIDE_KEYS``).

        A value of None means no override.  An overridden field is no longer
        randomised.  On an explicit layout, rows, cols and spacing_d must be
        given together (the layout becomes a grid); turbine_xy_m makes a grid
        explicit.  An unknown keyword raises :class:`UnknownOverrideError` (a TypeError
        and a ValueError) naming it.
        """
        given = {k: v for k, v in overrides.items() if v is not None}
        for key in given:
            if key not in _OVERRIDES:
                raise UnknownOverrideError(
                    f"scenario '{excerpt(self.name, 64)}': got an unexpected keyword argument {shown(key)}, not a scenario override "
                    f"(allowed: {', '.join(OVERRIDE_KEYS)})"
                )
        if not given:
            return self
        with _named(self.name):
            by_section: dict[str, dict[str, Any]] = {"wind": {}, "layout": {}, "reference": {}, "": {}}
            for key, value in given.items():
                by_section[_OVERRIDES[key]][key] = value
            with under("wind"):
                wind = replace(self.wind, **by_section["wind"])
            with under("reference"):
                reference = replace(self.reference, **by_section["reference"])
            with under("layout"):
                layout = self._overridden_layout(by_section["layout"])
            randomize = self._randomize_without(given)
            return replace(self, layout=layout, wind=wind, reference=reference, randomize=randomize, **by_section[""])

    def _overridden_layout(self, changes: dict[str, Any]) -> Layout:
        if not changes:
            return self.layout
        if "turbine_xy_m" in changes:
            if len(changes) > 1:
                raise FieldError("turbine_xy_m", "cannot be overridden together with rows, cols or spacing_d")
            return Layout(turbine_xy_m=changes["turbine_xy_m"])
        if self.layout.is_grid:
            return replace(self.layout, **changes)
        missing = [k for k in Layout.GRID_KEYS if k not in changes]
        if missing:
            reason = "needed: on an explicit turbine_xy_m layout override rows, cols and spacing_d together"
            raise FieldError(missing[0], reason)
        return Layout(**changes)

    def _randomize_without(self, given: Mapping[str, Any]) -> Randomization | None:
        """The randomize block without the fields that were overridden."""
        if self.randomize is None:
            return None
        dropped = {k: None for k in given if k in {f.name for f in fields(Randomization)}}
        remaining = {f.name: getattr(self.randomize, f.name) for f in fields(Randomization)}
        remaining.update(dropped)
        if all(v is None for v in remaining.values()):
            return None
        return Randomization(**remaining)

    # ---------------------------------------------------------------- dicts

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a plain dict in the file format (YAML-safe); ``from_dict`` reads it back."""
        out: dict[str, Any] = {
            "version": self.version,
            "name": self.name,
            "description": self.description,
            "layout": self.layout.to_dict(),
            "wind": self.wind.to_dict(),
            "reference": self.reference.to_dict(),
            "episode_s": self.episode_s,
            "eval_start_s": self.eval_start_s,
            "control_dt_s": self.control_dt_s,
        }
        if self.randomize is not None:
            out["randomize"] = self.randomize.to_dict()
        for key in ("tier", "group"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.outage is not None:
            out["outage"] = self.outage.to_dict()
        if self.measurement != Measurement():
            out["measurement"] = self.measurement.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: Any, *, base_dir: str | Path | None = None, source: str = "?") -> Scenario:
        """Read a scenario from a dict in the file format, strictly (:func:`apc_env.loader.load`).

        ``source`` names the scenario in error messages until its ``name`` is
        known; ``base_dir`` resolves a relative csv signal path.
        """
        name = data.get("name") if isinstance(data, Mapping) else None
        with _named(name if isinstance(name, str) else source):
            if isinstance(data, Mapping) and "version" in data:  # first: another version has other keys
                _check_version(data["version"])
            return load(cls, data, base_dir=Path(base_dir) if base_dir else None)


@contextmanager
def _named(name: str) -> Iterator[None]:
    """Prefix errors raised inside with ``scenario 'name': `` (once; a long name cut short)."""
    try:
        yield
    except ValueError as err:
        if str(err).startswith("scenario '"):
            raise
        raise ValueError(f"scenario '{excerpt(name, 64)}': {err}") from None


# --------------------------------------------------------------------------- files


def scenarios_dir() -> Path:
    """The folder of the shipped scenario files (see the module docstring)."""
    packaged = resources.files("apc_env").joinpath("_configs", "scenarios")
    if packaged.is_dir():
        return Path(str(packaged))
    checkout = Path(__file__).resolve().parent.parent / "configs" / "scenarios"
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"no scenario folder: neither {packaged} nor {checkout} exists")


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


def _read_file(path: Path, expect_name: str | None = None) -> Scenario:
    """Load one scenario file; a shipped file's ``name`` must be its file name."""
    data = read_yaml(path, "scenario file")
    if not isinstance(data, Mapping):  # not a scenario: say what it holds, never its content
        raise ValueError(f"scenario file '{path}': not a scenario file (a YAML mapping of "
                         f"{', '.join(Scenario.TOP_KEYS[:4])}, ...): it holds a {type(data).__name__}")
    scenario = Scenario.from_dict(data, base_dir=path.parent, source=path.stem)
    if expect_name is not None and scenario.name != expect_name:
        raise ValueError(f"scenario '{excerpt(scenario.name, 64)}': name: must equal the file name {expect_name!r} ({path})")
    return scenario


def load_scenario(spec: str | os.PathLike[str] | Scenario | Mapping[str, Any], **overrides: Any) -> Scenario:
    """A scenario from a shipped name, a YAML path, a dict or a Scenario, with overrides.

    ``spec`` is looked up first among ``list_scenarios()``; a string ending
    in .yaml or .yml, naming an existing file, or a path object is read as a
    file.  Keyword overrides (``OVERRIDE_KEYS``, e.g. ``wind_speed_m_s=13``)
    replace fields; None means no override.  Raises ValueError for an unknown
    name (listing the known ones), an invalid file or an unknown override.
    """
    if isinstance(spec, Scenario):
        scenario = spec
    elif isinstance(spec, Mapping):
        scenario = Scenario.from_dict(spec, source="<dict>")
    elif isinstance(spec, (str, os.PathLike)):
        scenario = _resolve_name_or_path(spec)
    else:
        raise ValueError(f"scenario: expected a name, a path, a dict or a Scenario, got {type(spec).__name__}")
    return scenario.with_overrides(**overrides)


def _resolve_name_or_path(spec: str | os.PathLike[str]) -> Scenario:
    names = list_scenarios()
    if isinstance(spec, str) and spec in names:
        return _read_file(scenarios_dir() / f"{spec}.yaml", expect_name=spec)
    try:
        check_path_text(os.fspath(spec), "scenario")
    except UnsafeFileError as err:
        raise ValueError(str(err)) from None
    path = Path(spec).expanduser()
    if not isinstance(spec, str) or path.suffix in (".yaml", ".yml") or _exists(path):
        return _read_file(path)  # anything there is read as a file: a FIFO or a device is refused by name
    raise ValueError(f"unknown scenario {shown(spec)}; known scenarios: {', '.join(names)} (or give a path to a "
                     ".yaml file)")


def _exists(path: Path) -> bool:
    """Whether anything is at ``path`` (a file, a folder, a FIFO, a device), never raising."""
    try:
        os.stat(path)
    except (OSError, ValueError):
        return False
    return True
