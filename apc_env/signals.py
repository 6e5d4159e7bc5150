"""Normalised grid reference signals r(t).

A signal is dimensionless and mostly within [-1, 1]; a scenario turns it into
a farm power reference P_ref = N P_rated (base + amplitude r(t)).  Every
signal is a frozen dataclass with the same small protocol:

``value(t_s) -> np.ndarray``
    Vectorised over ``t_s``, seconds since the signal started; the output has
    the shape of the input.  Times before 0 give r(0).
``to_spec() -> dict``
    The spec dict that ``make_signal`` turns back into an equal signal (so a
    resolved scenario can be written out and reloaded).

Kinds (the ``kind`` key of a spec; keys marked * are optional):

========== ======================================= ==============================
kind       keys                                    r(t)
========== ======================================= ==============================
agc        offset_s* (0)                           TU Delft AGC test record,
                                                   starting ``offset_s`` into it
constant   level                                   level
steps      times_s, levels                         levels[k] from times_s[k] on;
                                                   times_s[0] must be 0
ramp       start_s, duration_s, from, to           from, linear to ``to``, hold
synthetic  style (fast|slow), seed, duration_s*    seeded regulation-like noise
           (3600)
csv        path, column*                           a user file, interpolated
========== ======================================= ==============================

``make_signal(spec)`` validates a spec strictly, with the package's one loader
(:mod:`apc_env.loader`: each field's type and range beside it): an unknown or missing key,
a wrong type, NaN or inf, a value out of range raises ``ValueError`` naming the key and the kind.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache, lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from apc_env.core.ufuncs import power
from apc_env.loader import FieldError, Range, checked, load, rule
from apc_env.safeio import UnsafeFileError, excerpt, read_regular

__all__ = [
    "AGC_RECORD_S",
    "MAX_CSV_BYTES",
    "AgcSignal",
    "ConstantSignal",
    "CsvSignal",
    "RampSignal",
    "Signal",
    "SIGNAL_KINDS",
    "StepsSignal",
    "SyntheticSignal",
    "agc_record",
    "make_signal",
    "synthetic_series",
]

MAX_CSV_BYTES = 16 << 20
"""The largest ``csv`` signal file read, bytes (16 MiB: a day at 0.25 s in ``time_s,value`` rows; the AGC
record is 26 kB). Larger files are refused before they are read."""

AGC_RECORD_S = 2400.0
"""Length of the AGC test record in seconds (1201 samples, 2 s apart)."""

SYNTHETIC_BANDS_HZ: dict[str, tuple[float, float]] = {
    "fast": (0.01, 0.1),  # PJM RegD-like: dynamic, energy-neutral, minutes
    "slow": (0.001, 0.01),  # PJM RegA-like: traditional AGC, tens of minutes
}
"""Pass band of each synthetic style, Hz."""


@runtime_checkable
class Signal(Protocol):
    """What every reference signal provides."""

    kind: ClassVar[str]

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """r at ``t_s`` seconds since the signal started (r(0) for t < 0)."""
        ...

    def to_spec(self) -> dict[str, Any]:
        """The spec dict that ``make_signal`` turns back into this signal."""
        ...


# --------------------------------------------------------------------------- checks


def _shown(value: Any) -> str:
    """``value`` for a message: a bounded repr (:func:`apc_env.safeio.excerpt`)."""
    return excerpt(repr(value) if isinstance(value, str) else value, 60)


def _fail(kind: str, key: str, reason: str) -> ValueError:
    return ValueError(f"signal kind '{kind}': {key}: {reason}")


def _clock(t_s: ArrayLike) -> np.ndarray:
    """Signal time as a float array, with t < 0 mapped to 0 (r(t < 0) = r(0))."""
    return np.maximum(np.asarray(t_s, dtype=float), 0.0)


def _set(obj: Any, name: str, value: Any) -> None:
    """Set a derived field of a frozen dataclass in ``__post_init__``."""
    object.__setattr__(obj, name, value)


def _path_text(value: Any, **_context: Any) -> str | Path:
    """A csv signal's path: a string (or a ``Path``), read when the signal is made."""
    if not isinstance(value, (str, Path)):
        raise FieldError("", f"must be a string, got {type(value).__name__}")
    return value


def _kind_error(kind: str, err: FieldError) -> ValueError:
    """A field error of a signal, prefixed with ``signal kind 'kind': ``."""
    return _fail(kind, err.path, err.reason) if err.path else ValueError(f"signal kind '{kind}': {err.reason}")


def _checked_signal(cls: type) -> type:
    """:func:`apc_env.loader.checked`, its errors naming the signal's kind."""
    checked(cls)
    check = cls.__post_init__

    def __post_init__(self: Any) -> None:  # noqa: N807 - the dataclass hook
        try:
            check(self)
        except FieldError as err:
            raise _kind_error(self.kind, err) from None

    cls.__post_init__ = __post_init__
    return cls


# --------------------------------------------------------------------------- tables


def _parse_table(text: str, source: str, column: str | None) -> tuple[np.ndarray, np.ndarray]:
    """Read ``time_s`` and one value column from CSV text, strictly.

    Raises ValueError naming the problem: a missing column, a row of the wrong
    width, a field that is not a number, NaN or inf, fewer than two rows, or a
    time column that is not strictly increasing. Rows are parsed one at a time
    into one preallocated array; messages quote at most a short excerpt of a field.
    """
    rows = (row for row in csv.reader(io.StringIO(text)) if any(c.strip() for c in row))
    try:
        first = next(rows, None)
        if first is None:
            raise ValueError(f"{source}: empty file")
        header = [h.strip() for h in first]
        if "time_s" not in header:
            raise ValueError(f"{source}: missing column 'time_s' (columns: {_shown(header)})")
        if column is None:
            others = [h for h in header if h != "time_s"]
            if len(others) != 1:
                raise ValueError(f"{source}: give 'column', the file has value columns {_shown(others)}")
            column = others[0]
        if column not in header:
            raise ValueError(f"{source}: missing column '{excerpt(column, 40)}' (columns: {_shown(header)})")
        i_t, i_v = header.index("time_s"), header.index(column)
        data = np.empty((text.count("\n") + 1, 2))
        n = -1
        for n, row in enumerate(rows):
            if len(row) != len(header):
                raise ValueError(f"{source}: line {n + 2}: {len(row)} fields, the header has {len(header)}")
            for j, i in enumerate((i_t, i_v)):
                try:
                    data[n, j] = float(row[i])
                except ValueError:
                    raise ValueError(f"{source}: line {n + 2}: {excerpt(header[i], 40)}: not a number: "
                                     f"{_shown(row[i])}") from None
    except csv.Error as err:
        raise ValueError(f"{source}: not a CSV table ({excerpt(str(err), 60)})") from None
    data = data[: n + 1].copy()
    t, v = data[:, 0], data[:, 1]
    if len(t) < 2:
        raise ValueError(f"{source}: needs at least two rows of data, got {len(t)}")
    for name, col in (("time_s", t), (column, v)):
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise ValueError(f"{source}: line {bad[0] + 2}: {excerpt(name, 40)}: NaN or inf")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        k = back[0] + 1
        raise ValueError(
            f"{source}: line {k + 2}: time_s must be strictly increasing, got {t[k]:g} after {t[k - 1]:g}"
        )
    t.flags.writeable = False
    v.flags.writeable = False
    return t, v


@cache
def agc_record() -> tuple[np.ndarray, np.ndarray]:
    """The AGC test record as read-only arrays ``(time_s, r)``, loaded once.

    A 40-minute normalised regulation test signal at 2 s resolution (1201
    samples, 0 to 2400 s, r within about [-0.93, 1]).  It is the signal of TU
    Delft's active power control studies, and of Gonzalez Silva et al. (ECC
    2021); it ships as AGCdata.mat in JeanGonzalezSilva/DR-basic (Apache-2.0)
    and as P_reference.mat in TUDelft-DataDrivenControl/WFSim (MIT).  See
    apc_env/data/NOTICE.md.
    """
    text = resources.files("apc_env").joinpath("data", "signals", "AGCdata.csv").read_text()
    return _parse_table(text, "AGCdata.csv", "normalized_signal")


@lru_cache(maxsize=64)
def synthetic_series(style: str, seed: int, duration_s: float) -> np.ndarray:
    """A seeded regulation-like signal at 1 s resolution, read-only, peak |r| = 1.

    Gaussian white noise from ``numpy.random.default_rng(seed)`` is shaped in
    the frequency domain to a 1/f power spectrum (equal power per octave)
    inside the style's band ``SYNTHETIC_BANDS_HZ``, with a second-order
    roll-off below it and a fourth-order one above, then made zero-mean and
    scaled to a peak of 1.  Noise is drawn for twice the duration and the
    first half kept, so that the end does not wrap round onto the start.
    ``fast`` resembles PJM's dynamic regulation signal RegD (zero-mean,
    energy-neutral-ish, frequent moves: about 300 zero crossings an hour);
    ``slow`` resembles PJM's traditional signal RegA and the AGC record
    (about 30 an hour; the record has 13 in 40 minutes).
    Reference: PJM Manual 12, Balancing Operations (regulation signals RegA
    and RegD, and PJM's normalised regulation test signals; the paper cites it
    as Pilong 2013).  The bands are a reading of those signals, not PJM data.
    Same arguments, same numbers; no global random state is used.
    """
    lo, hi = SYNTHETIC_BANDS_HZ[style]
    n = int(math.floor(duration_s)) + 1
    m = 2 * n
    white = np.random.default_rng(seed).standard_normal(m)
    f = np.fft.rfftfreq(m, d=1.0)
    gain = np.zeros_like(f)
    fp = f[1:]
    gain[1:] = np.sqrt((lo / fp) / ((1.0 + power(lo / fp, 4.0)) * (1.0 + power(fp / hi, 8.0))))
    x = np.fft.irfft(np.fft.rfft(white) * gain, n=m)[:n]
    x -= x.mean()
    x /= np.max(np.abs(x))
    x.flags.writeable = False
    return x


# --------------------------------------------------------------------------- kinds


@dataclass(frozen=True)
@_checked_signal
class AgcSignal:
    """The AGC test record (see ``agc_record``), linearly interpolated.

    ``offset_s`` is where in the 2400 s record the signal starts, so r(t) =
    record(t + offset_s).  Beyond the end of the record the last value is
    held (r = 0.379); choose ``offset_s <= 2400 - signal duration`` to avoid
    that.  The paper uses ``offset_s = 0``.
    """

    kind: ClassVar[str] = "agc"
    REQUIRED: ClassVar[tuple[str, ...]] = ()
    OPTIONAL: ClassVar[tuple[str, ...]] = ("offset_s",)

    offset_s: float = rule(0.0, range=Range(0.0, AGC_RECORD_S, "s", "the AGC record"))

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """r(t) = record(t + offset_s); held at the ends of the record."""
        t, r = agc_record()
        return np.interp(_clock(t_s) + self.offset_s, t, r)

    def to_spec(self) -> dict[str, Any]:
        """The spec of this signal."""
        return {"kind": self.kind, "offset_s": self.offset_s}


@dataclass(frozen=True)
@_checked_signal
class ConstantSignal:
    """A constant level, e.g. a plain derate (r = 0 keeps P_ref at the base)."""

    kind: ClassVar[str] = "constant"
    REQUIRED: ClassVar[tuple[str, ...]] = ("level",)
    OPTIONAL: ClassVar[tuple[str, ...]] = ()

    level: float = rule()

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """``level`` everywhere."""
        return np.full(np.shape(t_s), self.level)

    def to_spec(self) -> dict[str, Any]:
        """The spec of this signal."""
        return {"kind": self.kind, "level": self.level}


@dataclass(frozen=True)
@_checked_signal
class StepsSignal:
    """Piecewise constant: ``levels[k]`` from ``times_s[k]`` until the next time.

    ``times_s`` starts at 0 and increases strictly; the lists have one length.
    """

    kind: ClassVar[str] = "steps"
    REQUIRED: ClassVar[tuple[str, ...]] = ("times_s", "levels")
    OPTIONAL: ClassVar[tuple[str, ...]] = ()

    times_s: tuple[float, ...] = rule()
    levels: tuple[float, ...] = rule()

    def _check(self) -> None:
        times, levels = self.times_s, self.levels
        if len(times) != len(levels):
            raise FieldError("levels", f"needs one level per time: {len(levels)} levels, {len(times)} times")
        if times[0] != 0.0:
            raise FieldError("times_s", f"must start at 0, got {times[0]:g}")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise FieldError("times_s", "must be strictly increasing")

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """The level of the last step at or before t."""
        idx = np.searchsorted(np.asarray(self.times_s), _clock(t_s), side="right") - 1
        return np.asarray(self.levels)[idx]

    def to_spec(self) -> dict[str, Any]:
        """The spec of this signal."""
        return {"kind": self.kind, "times_s": list(self.times_s), "levels": list(self.levels)}


@dataclass(frozen=True)
@_checked_signal
class RampSignal:
    """``from`` until ``start_s``, linear to ``to`` over ``duration_s``, then ``to``."""

    kind: ClassVar[str] = "ramp"
    REQUIRED: ClassVar[tuple[str, ...]] = ("start_s", "duration_s", "from", "to")
    OPTIONAL: ClassVar[tuple[str, ...]] = ()

    start_s: float = rule(range=Range(0.0, unit="s"))
    duration_s: float = rule(range=Range(0.0, unit="s", lo_open=True))
    from_level: float = rule(key="from")
    to_level: float = rule(key="to")

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """The ramp at t."""
        frac = np.clip((_clock(t_s) - self.start_s) / self.duration_s, 0.0, 1.0)
        return self.from_level + (self.to_level - self.from_level) * frac

    def to_spec(self) -> dict[str, Any]:
        """The spec of this signal (keys ``from`` and ``to``)."""
        return {
            "kind": self.kind,
            "start_s": self.start_s,
            "duration_s": self.duration_s,
            "from": self.from_level,
            "to": self.to_level,
        }


@dataclass(frozen=True)
@_checked_signal
class SyntheticSignal:
    """A seeded regulation-like signal (see ``synthetic_series``), 1 s samples.

    ``style`` is ``fast`` (RegD-like, band 0.01 to 0.1 Hz) or ``slow``
    (RegA-like, band 0.001 to 0.01 Hz); ``seed`` a non-negative integer;
    ``duration_s`` the generated length (the peak of 1 is over it).  Beyond
    ``duration_s`` the last value is held.
    """

    kind: ClassVar[str] = "synthetic"
    REQUIRED: ClassVar[tuple[str, ...]] = ("style", "seed")
    OPTIONAL: ClassVar[tuple[str, ...]] = ("duration_s",)

    style: str = rule(choices=sorted(SYNTHETIC_BANDS_HZ))
    seed: int = rule(range=Range(0))
    duration_s: float = rule(3600.0, range=Range(1.0, 86400.0, "s"))

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """The series, linearly interpolated between its 1 s samples."""
        r = synthetic_series(self.style, self.seed, self.duration_s)
        return np.interp(_clock(t_s), np.arange(r.size, dtype=float), r)

    def to_spec(self) -> dict[str, Any]:
        """The spec of this signal."""
        return {"kind": self.kind, "style": self.style, "seed": self.seed, "duration_s": self.duration_s}


@dataclass(frozen=True)
@_checked_signal
class CsvSignal:
    """A user file with a ``time_s`` column and a value column, interpolated.

    ``column`` names the value column; it may be left out when the file has
    exactly one column besides ``time_s``.  The file is read, strictly, when
    the signal is made: a missing column, a NaN, or a time column that is not
    strictly increasing raises ValueError.  r(t) holds the first value before
    the first time and the last value after the last.  ``path`` is stored
    absolute; ``make_signal`` resolves a relative one against ``base_dir``
    (the scenario file's folder) or else the working directory.
    """

    kind: ClassVar[str] = "csv"
    REQUIRED: ClassVar[tuple[str, ...]] = ("path",)
    OPTIONAL: ClassVar[tuple[str, ...]] = ("column",)

    path: str = rule(parse=_path_text)
    column: str | None = None
    _t: np.ndarray = field(init=False, repr=False, compare=False)
    _r: np.ndarray = field(init=False, repr=False, compare=False)

    def _check(self) -> None:
        """Read the file (its path's errors under ``path``)."""
        try:
            path = Path(self.path).expanduser().resolve()
            text = read_regular(path, MAX_CSV_BYTES, "signal file").decode()
        except (UnsafeFileError, OSError) as err:
            raise FieldError("path", str(err) if isinstance(err, UnsafeFileError) else
                             f"cannot read {_shown(str(self.path))}: {err.strerror or err}") from None
        except UnicodeDecodeError:
            raise FieldError("path", f"{_shown(str(path))} is not a text file (not CSV)") from None
        try:
            t, r = _parse_table(text, str(path), self.column)
        except ValueError as err:
            raise FieldError("path", str(err)) from None
        _set(self, "path", str(path))
        _set(self, "_t", t)
        _set(self, "_r", r)

    def value(self, t_s: ArrayLike) -> np.ndarray:
        """The file's values, linearly interpolated, held at the ends."""
        return np.interp(_clock(t_s), self._t, self._r)

    def to_spec(self) -> dict[str, Any]:
        """The spec of this signal (with the absolute path)."""
        spec: dict[str, Any] = {"kind": self.kind, "path": self.path}
        if self.column is not None:
            spec["column"] = self.column
        return spec


SIGNAL_KINDS: dict[str, type] = {
    cls.kind: cls for cls in (AgcSignal, ConstantSignal, StepsSignal, RampSignal, SyntheticSignal, CsvSignal)
}
"""Each signal kind's class, by the spec's ``kind``."""

def make_signal(spec: Mapping[str, Any] | Signal, *, base_dir: str | Path | None = None) -> Signal:
    """Make a signal from a spec dict such as ``{"kind": "agc", "offset_s": 0}``.

    Keys are checked strictly against the kind (see the module docstring): an
    unknown or missing key raises ValueError naming the key and the kind.  A
    signal object is returned unchanged.  ``base_dir`` resolves a relative
    ``path`` of a ``csv`` signal.
    """
    if isinstance(spec, tuple(SIGNAL_KINDS.values())):
        return spec  # type: ignore[return-value]
    known = ", ".join(SIGNAL_KINDS)
    if not isinstance(spec, Mapping):
        raise ValueError(f"signal: must be a mapping with a 'kind' key, got {type(spec).__name__}")
    if "kind" not in spec:
        raise ValueError(f"signal: missing key 'kind' (one of: {known})")
    kind = spec["kind"]
    cls = SIGNAL_KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ValueError(f"signal: kind: unknown kind {_shown(kind)} (one of: {known})")
    params = dict(spec)
    if cls is CsvSignal and base_dir is not None and isinstance(params.get("path"), str):
        params["path"] = str(Path(base_dir) / Path(params["path"]).expanduser())
    try:
        return load(cls, params, ignore=("kind",))
    except FieldError as err:
        raise _kind_error(kind, err) from None
