"""The one strict loader (apc_env.loader): keys, types, ranges with units, nesting, and checks made once."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import pytest

from apc_env.core.farm import CONDITION_RANGES, FarmConditions, grid_layout
from apc_env.loader import FieldError, Range, checked, field_rule, load, rule
from apc_env.scenario import Randomization, Wind


@dataclass(frozen=True)
@checked
class _Inner:
    speed_m_s: float = rule(range=Range(3.0, 25.0, "m/s", "the table"))
    count: int = rule(1, range=Range(1))

    def _check(self) -> None:
        if self.speed_m_s > 20.0 and self.count > 1:
            raise FieldError("count", "must be 1 above 20 m/s")


@dataclass(frozen=True)
@checked
class _Outer:
    inner: _Inner
    names: tuple[str, ...] = rule(("a",), choices=("a", "b"))
    band: tuple[float, float] | None = rule(None, range=Range(0.0, 1.0))
    version: int = rule(1, required=True)


@dataclass
class _Args:  # not checked: the loader converts its values before building it
    rate: float
    layers: list[int]
    mode: Literal["fast", "slow"]
    limit: float | None
    scenario: str | list[str]
    extra: dict


def test_a_range_says_its_bounds_unit_and_reason() -> None:
    assert Range(3.0, 25.0, "m/s", "the table").describe() == "within [3, 25] m/s (the table)"
    assert Range(0.0, 360.0, "deg", hi_open=True).describe() == "within [0, 360) deg"
    assert Range(0.0, unit="s", lo_open=True).describe() == "> 0 s"
    assert Range(1).describe() == ">= 1"
    with pytest.raises(FieldError, match=r"^x: must be within \[3, 25\] m/s \(the table\), got 40$"):
        Range(3.0, 25.0, "m/s", "the table").check("x", 40.0)


def test_load_names_unknown_missing_and_bad_keys() -> None:
    good = {"inner": {"speed_m_s": 12}, "version": 1}
    out = load(_Outer, good)
    assert out == _Outer(_Inner(12.0), version=1) and isinstance(out.inner.speed_m_s, float)
    cases = [
        ({**good, "colour": 1}, r"^colour: unknown key \(allowed: inner, version, names, band\)$"),
        ({"inner": {"speed_m_s": 12}}, r"^version: missing key$"),  # a default, but required in a file
        ({**good, "inner": {}}, r"^inner\.speed_m_s: missing key$"),
        ({**good, "inner": {"speed_m_s": 40}}, r"^inner\.speed_m_s: must be within \[3, 25\] m/s \(the table\), got 40$"),
        ({**good, "inner": {"speed_m_s": True}}, r"^inner\.speed_m_s: must be a number, got bool True$"),
        ({**good, "inner": {"speed_m_s": "1e3"}}, r"YAML 1\.1 reads 1e-4 as a string"),
        ({**good, "inner": {"speed_m_s": float("nan")}}, r"^inner\.speed_m_s: must be finite"),
        ({**good, "inner": {"speed_m_s": 12, "count": 2.0}}, r"^inner\.count: must be an integer, got float 2\.0$"),
        ({**good, "inner": {"speed_m_s": 22, "count": 2}}, r"^inner\.count: must be 1 above 20 m/s$"),
        ({**good, "inner": [1]}, r"^inner: must be a mapping of keys \(speed_m_s, count\), got list$"),
        ({**good, "names": ["a", "c"]}, r"^names: unknown name 'c' \(allowed: a, b\)$"),
        ({**good, "names": ["a", "a"]}, r"^names: names must be distinct"),
        ({**good, "band": [0.5, 0.2]}, r"^band: low must be <= high, got \[0\.5, 0\.2\]$"),
        ({**good, "band": [0.5, 2]}, r"^band: must be within \[0, 1\], got 2$"),
        ({**good, "band": 0.5}, r"^band: must be a \[low, high\] list, got 0\.5$"),
    ]
    for data, match in cases:
        with pytest.raises(FieldError, match=match):
            load(_Outer, data)


def test_an_instance_is_checked_however_it_is_made() -> None:
    with pytest.raises(FieldError, match=r"^speed_m_s: must be within \[3, 25\]"):
        _Inner(2.0)
    with pytest.raises(FieldError, match=r"^count: must be >= 1, got 0$"):
        replace(_Inner(5.0), count=0)
    assert _Outer({"speed_m_s": 5}).inner == _Inner(5.0)  # a mapping for a nested field is loaded
    assert _Outer(_Inner(5.0), names=["b"]).names == ("b",)  # normalised: a tuple, as the hint says


def test_an_unchecked_class_is_converted_by_the_loader() -> None:
    data = {"rate": 1, "layers": [64, 64], "mode": "fast", "limit": None, "scenario": ["a", "b"], "extra": {}}
    args = load(_Args, data)
    assert args.rate == 1.0 and isinstance(args.rate, float) and args.scenario == ["a", "b"]
    cases = [
        ({"layers": [64, "x"]}, r"^layers\[1\]: must be an integer, got str 'x'$"),
        ({"mode": "medium"}, r"^mode: must be one of fast, slow, got 'medium'$"),
        ({"limit": "x"}, r"^limit: must be a number, got str 'x'$"),
        ({"scenario": 5}, r"^scenario: must be a string or a list, got int 5$"),
        ({"extra": [1]}, r"^extra: must be a mapping"),
    ]
    for change, match in cases:
        with pytest.raises(FieldError, match=match):
            load(_Args, {**data, **change})


def test_an_unknown_key_among_many_names_the_nearest() -> None:
    fields = {f"option_{i}": 0 for i in range(20)}
    Many = dataclass(type("Many", (), {"__annotations__": {k: "int" for k in fields}}))
    with pytest.raises(FieldError, match=r"^option_1x: unknown key \(did you mean 'option_1'"):
        load(Many, {**fields, "option_1x": 0})


def test_a_randomised_range_takes_its_fields_range() -> None:
    """One owner per range: the randomize block's ends are checked against the drawn field's own range."""
    for name in ("wind_speed_m_s", "wind_direction_deg", "turbulence_intensity", "direction_change_deg"):
        assert field_rule(Randomization, name).range is field_rule(Wind, name).range


def test_the_wind_direction_range_has_one_owner() -> None:
    """[0, 360) at the start, in the core and in the scenario alike: 360 is written 0."""
    direction = field_rule(Wind, "wind_direction_deg").range
    assert (direction.lo, direction.hi, direction.hi_open) == (*CONDITION_RANGES["wind_direction_deg"], True)
    xy = grid_layout(1, 2, 5.0)[None]
    FarmConditions(xy, [12.0], [359.9], [0.08], [0.0])
    for bad in (360.0, -1.0):
        with pytest.raises(ValueError, match=r"wind_direction_deg: must lie in \[0\.0, 360\.0\)"):
            FarmConditions(xy, [12.0], [bad], [0.08], [0.0])
    turning = FarmConditions(xy, [12.0], [350.0], [0.08], [0.0], direction_times_s=[[0.0, 10.0]],
                             direction_deg=[[350.0, 370.0]])  # a turn past north is not wrapped
    assert np.all(turning.turning)


def test_a_field_may_have_another_key_and_a_caller_may_read_one() -> None:
    """A file's key that cannot be a field's name (``from``), and a key the caller read (``kind``)."""

    @dataclass(frozen=True)
    @checked
    class Ramp:
        from_level: float = rule(key="from")

    assert load(Ramp, {"kind": "ramp", "from": 1}, ignore=("kind",)) == Ramp(1.0)
    with pytest.raises(FieldError, match=r"^from: must be a number, got str 'x'$"):
        load(Ramp, {"from": "x"})
    with pytest.raises(FieldError, match=r"^from_level: unknown key \(allowed: kind, from\)$"):
        load(Ramp, {"from_level": 1}, ignore=("kind",))
