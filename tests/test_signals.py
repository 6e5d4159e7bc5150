"""Reference signals: the AGC record, the synthetic styles, the csv loader, strict specs."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from apc_env.signals import (
    AGC_RECORD_S,
    SIGNAL_KINDS,
    SYNTHETIC_BANDS_HZ,
    AgcSignal,
    CsvSignal,
    SyntheticSignal,
    agc_record,
    make_signal,
    synthetic_series,
)


def _agc_csv() -> np.ndarray:
    """The packaged AGC file, read independently of apc_env.signals."""
    path = resources.files("apc_env").joinpath("data", "signals", "AGCdata.csv")
    return np.loadtxt(str(path), delimiter=",", skiprows=1)


# --------------------------------------------------------------------------- agc


def test_agc_record_shape_and_range() -> None:
    t, r = agc_record()
    assert t.shape == r.shape == (1201,)
    assert t[0] == 0.0 and t[-1] == AGC_RECORD_S
    np.testing.assert_allclose(np.diff(t), 2.0)
    assert -0.95 < r.min() < -0.9 and r.max() == pytest.approx(1.0)
    assert not r.flags.writeable  # the cache cannot be corrupted by a caller


def test_agc_matches_csv_at_sample_points() -> None:
    data = _agc_csv()
    signal = make_signal({"kind": "agc"})
    np.testing.assert_array_equal(signal.value(data[:, 0]), data[:, 1])


@pytest.mark.parametrize("offset_s", [0.0, 600.0, 1400.0])
def test_agc_offset_shifts_the_record(offset_s: float) -> None:
    data = _agc_csv()
    signal = AgcSignal(offset_s=offset_s)
    keep = data[:, 0] + offset_s <= AGC_RECORD_S
    t = data[keep, 0]
    shift = int(offset_s / 2)
    np.testing.assert_array_equal(signal.value(t), data[shift : shift + t.size, 1])


def test_agc_interpolates_linearly_and_holds_at_the_ends() -> None:
    data = _agc_csv()
    signal = AgcSignal()
    np.testing.assert_allclose(signal.value(np.array([1.0, 3.0])), (data[:2, 1] + data[1:3, 1]) / 2)
    np.testing.assert_array_equal(signal.value(np.array([-50.0, -1e-3])), [data[0, 1]] * 2)  # t < 0: r(0)
    np.testing.assert_array_equal(signal.value(np.array([2400.0, 2500.0, 1e6])), [data[-1, 1]] * 3)
    late = AgcSignal(offset_s=2000.0)
    assert late.value(1000.0) == data[-1, 1]  # beyond the record: last value held


def test_value_keeps_the_input_shape() -> None:
    t = np.arange(12.0).reshape(3, 4)
    for spec in (
        {"kind": "agc"},
        {"kind": "constant", "level": 0.3},
        {"kind": "steps", "times_s": [0, 5], "levels": [0, 1]},
        {"kind": "ramp", "start_s": 2, "duration_s": 4, "from": 0, "to": 1},
        {"kind": "synthetic", "style": "fast", "seed": 1, "duration_s": 100},
    ):
        assert make_signal(spec).value(t).shape == (3, 4)
        assert np.shape(make_signal(spec).value(1.5)) == ()


# --------------------------------------------------------------------------- simple kinds


def test_constant_steps_and_ramp_values() -> None:
    t = np.array([-1.0, 0.0, 4.9, 5.0, 7.0, 20.0])
    np.testing.assert_array_equal(make_signal({"kind": "constant", "level": -0.4}).value(t), [-0.4] * 6)
    steps = make_signal({"kind": "steps", "times_s": [0, 5, 10], "levels": [0.1, 0.5, -0.5]})
    np.testing.assert_array_equal(steps.value(t), [0.1, 0.1, 0.1, 0.5, 0.5, -0.5])
    ramp = make_signal({"kind": "ramp", "start_s": 5, "duration_s": 10, "from": -1, "to": 1})
    np.testing.assert_allclose(ramp.value(t), [-1, -1, -1, -1, -0.6, 1])


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"kind": "steps", "times_s": [1, 5], "levels": [0, 1]}, "times_s: must start at 0"),
        ({"kind": "steps", "times_s": [0, 5, 5], "levels": [0, 1, 2]}, "times_s: must be strictly increasing"),
        ({"kind": "steps", "times_s": [0, 5], "levels": [0]}, "levels: needs one level per time"),
        ({"kind": "ramp", "start_s": 0, "duration_s": 0, "from": 0, "to": 1}, "duration_s: must be > 0"),
    ],
)
def test_simple_kinds_reject_bad_values(spec: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_signal(spec)


# --------------------------------------------------------------------------- synthetic


@pytest.mark.parametrize("style", sorted(SYNTHETIC_BANDS_HZ))
def test_synthetic_same_seed_same_numbers(style: str) -> None:
    t = np.arange(0.0, 1000.0, 0.1)
    a = make_signal({"kind": "synthetic", "style": style, "seed": 7}).value(t)
    synthetic_series.cache_clear()  # regenerate from the seed, not from the cache
    b = SyntheticSignal(style=style, seed=7).value(t)
    np.testing.assert_array_equal(a, b)
    c = SyntheticSignal(style=style, seed=8).value(t)
    assert not np.allclose(a, c)


def test_synthetic_leaves_the_global_rng_alone() -> None:
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    synthetic_series.cache_clear()
    SyntheticSignal(style="fast", seed=3).value(np.arange(10.0))
    np.testing.assert_array_equal(np.random.get_state()[1], before)


@pytest.mark.parametrize("style", sorted(SYNTHETIC_BANDS_HZ))
def test_synthetic_is_normalised_zero_mean_and_in_its_band(style: str) -> None:
    lo, hi = SYNTHETIC_BANDS_HZ[style]
    for seed in range(3):
        x = synthetic_series(style, seed, 3600.0)
        assert x.shape == (3601,)
        assert np.max(np.abs(x)) == pytest.approx(1.0)
        assert abs(x.mean()) < 1e-12
        f = np.fft.rfftfreq(x.size)
        power = np.abs(np.fft.rfft(x)) ** 2
        assert power[(f >= lo) & (f <= hi)].sum() / power.sum() > 0.8


def test_fast_moves_more_often_than_slow() -> None:
    def crossings(style: str) -> int:
        x = synthetic_series(style, 0, 3600.0)
        return int(np.sum(np.diff(np.sign(x)) != 0))

    assert crossings("fast") > 100 > crossings("slow") > 10


def test_synthetic_holds_after_its_duration() -> None:
    signal = SyntheticSignal(style="slow", seed=1, duration_s=100.0)
    assert signal.value(100.0) == signal.value(500.0)


# --------------------------------------------------------------------------- csv


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_csv_signal_loads_and_interpolates(tmp_path: Path) -> None:
    path = _write(tmp_path / "r.csv", "time_s,r\n0,0.0\n10,1.0\n20,-1.0\n")
    signal = make_signal({"kind": "csv", "path": str(path)})
    np.testing.assert_allclose(signal.value(np.array([-5, 0, 5, 15, 30])), [0, 0, 0.5, 0, -1])


def test_csv_signal_picks_the_named_column_and_resolves_relative_paths(tmp_path: Path) -> None:
    _write(tmp_path / "two.csv", "a,time_s,b\n1,0,5\n2,1,6\n")
    signal = make_signal({"kind": "csv", "path": "two.csv", "column": "b"}, base_dir=tmp_path)
    assert isinstance(signal, CsvSignal)
    assert Path(signal.path) == (tmp_path / "two.csv").resolve()
    np.testing.assert_allclose(signal.value(np.array([0.0, 0.5])), [5.0, 5.5])


@pytest.mark.parametrize(
    "text, column, match",
    [
        ("t,r\n0,0\n1,1\n", None, "missing column 'time_s'"),
        ("time_s,r\n0,0\n1,1\n", "value", "missing column 'value'"),
        ("time_s,a,b\n0,0,0\n1,1,1\n", None, "give 'column'"),
        ("time_s,r\n0,0\n1,nan\n", None, "line 3: r: NaN"),
        ("time_s,r\n0,0\nnan,1\n", None, "line 3: time_s: NaN"),
        ("time_s,r\n0,0\n2,1\n1,2\n", None, "line 4: time_s must be strictly increasing"),
        ("time_s,r\n0,0\n0,1\n", None, "time_s must be strictly increasing"),
        ("time_s,r\n0,0\n1,x\n", None, "line 3: r: not a number"),
        ("time_s,r\n0,0\n1\n", None, "line 3: 1 fields"),
        ("time_s,r\n0,0\n", None, "at least two rows"),
        ("", None, "empty file"),
    ],
)
def test_csv_loader_errors(tmp_path: Path, text: str, column: str | None, match: str) -> None:
    spec = {"kind": "csv", "path": str(_write(tmp_path / "bad.csv", text))}
    if column is not None:
        spec["column"] = column
    with pytest.raises(ValueError, match=match):
        make_signal(spec)


def test_csv_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="signal kind 'csv': path: signal file .*nope.csv': cannot read it"):
        make_signal({"kind": "csv", "path": str(tmp_path / "nope.csv")})


# --------------------------------------------------------------------------- specs


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"kind": "agc", "offset": 3}, r"signal kind 'agc': offset: unknown key \(allowed: kind, offset_s\)"),
        ({"kind": "ramp", "start_s": 0, "duration_s": 1, "from": 0}, "signal kind 'ramp': to: missing key"),
        ({"kind": "constant"}, "signal kind 'constant': level: missing key"),
        ({"kind": "synthetic", "seed": 1}, "signal kind 'synthetic': style: missing key"),
        ({"offset_s": 0}, "missing key 'kind'"),
        ({"kind": "sine"}, "unknown kind 'sine' .*agc, constant, steps, ramp, synthetic, csv"),
        ({"kind": "agc", "offset_s": float("nan")}, "offset_s: must be finite"),
        ({"kind": "agc", "offset_s": "0"}, "offset_s: must be a number"),
        ({"kind": "agc", "offset_s": 2500}, r"offset_s: must be within \[0, 2400\]"),
        ({"kind": "constant", "level": True}, "level: must be a number"),
        ({"kind": "constant", "level": float("inf")}, "level: must be finite"),
        ({"kind": "synthetic", "style": "medium", "seed": 1}, "style: must be one of"),
        ({"kind": "synthetic", "style": "fast", "seed": 1.5}, "seed: must be an integer, got float 1.5"),
        ({"kind": "synthetic", "style": "fast", "seed": -1}, "seed: must be >= 0, got -1"),
        ({"kind": "steps", "times_s": "0 5", "levels": [0, 1]}, "times_s: must be a non-empty list of numbers"),
    ],
)
def test_make_signal_is_strict(spec: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_signal(spec)


def test_make_signal_rejects_a_non_mapping() -> None:
    with pytest.raises(ValueError, match="must be a mapping"):
        make_signal(["agc"])  # type: ignore[arg-type]


def test_specs_round_trip(tmp_path: Path) -> None:
    path = _write(tmp_path / "r.csv", "time_s,r\n0,0\n1,1\n")
    specs = [
        {"kind": "agc", "offset_s": 10.0},
        {"kind": "constant", "level": 0.25},
        {"kind": "steps", "times_s": [0.0, 3.0], "levels": [1.0, -1.0]},
        {"kind": "ramp", "start_s": 1.0, "duration_s": 2.0, "from": 0.0, "to": 1.0},
        {"kind": "synthetic", "style": "slow", "seed": 4, "duration_s": 900.0},
        {"kind": "csv", "path": str(path.resolve())},
    ]
    assert sorted(s["kind"] for s in specs) == sorted(SIGNAL_KINDS)
    for spec in specs:
        signal = make_signal(spec)
        assert signal.to_spec() == spec
        assert make_signal(signal.to_spec()) == signal
        assert make_signal(signal) is signal
