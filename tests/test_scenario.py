"""Scenarios: the paper's values, the farm reference, strict loading, overrides, draws, packaging."""

from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from apc_env.scenario import (
    OVERRIDE_KEYS,
    RATED_POWER_W,
    Layout,
    Scenario,
    TIERS,
    list_scenarios,
    load_scenario,
    scenarios_dir,
)
from apc_env.signals import AgcSignal, SyntheticSignal, agc_record

REPO = Path(__file__).resolve().parent.parent
PAPER = {"paper_12.25": 12.25, "paper_12.75": 12.75, "paper_13": 13.0, "paper_14": 14.0}
TEST_SET = [
    "test_easy_fast", "test_easy_slow", "test_easy_deep", "test_easy_4x2",
    "test_ccl_slow", "test_ccl_agc", "test_ccl_fast", "test_ccl_4x2",
    "test_tcl_slow", "test_tcl_agc", "test_tcl_high", "test_tcl_265",
    "test_field_turbulent", "test_field_turn", "test_field_outage", "test_field_scada", "test_field_5x5",
    "test_field_hornsrev",
]
VALIDATION = ["val_easy", "val_ccl_saturates", "val_tcl_saturates", "val_field"]
SHIPPED = sorted([*PAPER, "train_3x3", "train_3x3_short", "train_waked", "train_field", "train_waked_laminar", *TEST_SET, *VALIDATION])


def _paper_dict() -> dict[str, Any]:
    return yaml.safe_load((scenarios_dir() / "paper_12.75.yaml").read_text())


def _write(tmp_path: Path, data: dict[str, Any], name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _edit(data: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """A copy of ``data`` with ``dotted`` set to ``value`` (or deleted for ``...``)."""
    out = copy.deepcopy(data)
    *parents, last = dotted.split(".")
    node = out
    for key in parents:
        node = node[key]
    if value is ...:
        del node[last]
    else:
        node[last] = value
    return out


# --------------------------------------------------------------------------- shipped files


def test_list_scenarios_has_every_shipped_file() -> None:
    assert list_scenarios() == SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_round_trip(name: str, tmp_path: Path) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name and scenario.version == 1
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    assert load_scenario(_write(tmp_path, scenario.to_dict())) == scenario
    assert load_scenario(scenario) is scenario


@pytest.mark.parametrize("name, speed", PAPER.items())
def test_paper_scenarios_have_the_design_values(name: str, speed: float) -> None:
    s = load_scenario(name)
    assert (s.layout.rows, s.layout.cols, s.layout.spacing_d) == (3, 3, 5.0)
    assert s.layout.rotor_diameter_m == 126.0
    assert s.wind.wind_speed_m_s == speed
    assert s.wind.wind_direction_deg == 270.0
    assert 0.05 <= s.wind.turbulence_intensity <= 0.10  # wake-model calibration parameter
    assert s.wind.fluctuation_intensity == 0.0
    ref = s.reference
    assert (ref.initial_fraction, ref.signal_start_s, ref.base_fraction, ref.amplitude_fraction) == (0.5, 300.0, 0.5, 0.2)
    assert ref.signal == AgcSignal(offset_s=0.0)
    assert (s.episode_s, s.eval_start_s, s.control_dt_s) == (1000.0, 300.0, 0.1)
    assert (s.n_turbines, s.n_steps, s.eval_start_step) == (9, 10000, 3000)
    assert not s.is_random and s.randomize is None


def test_grid_positions_follow_the_numbering() -> None:
    xy = load_scenario("paper_13").layout.xy_m()
    assert xy.shape == (9, 2)
    for i in range(9):
        np.testing.assert_allclose(xy[i], [(i // 3) * 630.0, (i % 3) * 630.0])
    xy = load_scenario("test_easy_4x2").layout.xy_m()
    assert xy.shape == (8, 2)
    np.testing.assert_allclose(xy[7], [3 * 6 * 126.0, 6 * 126.0])


def test_the_suite_has_groups_and_tiers() -> None:
    """At least 12 test scenarios over at least 3 tiers; each tier has validation scenarios; the paper's
    four are the reproduction group."""
    scenarios = {n: load_scenario(n) for n in SHIPPED}
    assert {n for n, s in scenarios.items() if s.group == "reproduction"} == set(PAPER)
    tests = {n: s for n, s in scenarios.items() if s.group == "test"}
    assert sorted(tests) == sorted(TEST_SET) and len(tests) >= 12
    test_tiers = {s.tier for s in tests.values()}
    assert len(test_tiers) >= 3 and test_tiers <= set(TIERS)
    assert {s.tier for n, s in scenarios.items() if s.group == "validation"} == test_tiers
    assert all(s.group == "train" for n, s in scenarios.items() if n.startswith("train_"))
    assert all(n.startswith({"test": "test_", "validation": "val_", "train": "train_", "reproduction": "paper_"}[s.group])
               for n, s in scenarios.items())


@pytest.mark.parametrize("name", TEST_SET)
def test_two_seeds_of_a_test_scenario_draw_different_signals(name: str) -> None:
    sc = load_scenario(name)
    a, b = sc.draw(np.random.default_rng(0)), sc.draw(np.random.default_rng(1))
    t = np.arange(sc.reference.signal_start_s, sc.episode_s, 1.0)
    assert not np.array_equal(a.farm_reference_w(t), b.farm_reference_w(t))
    same = sc.draw(np.random.default_rng(0))
    np.testing.assert_array_equal(a.farm_reference_w(t), same.farm_reference_w(t))


def test_test_signals_are_held_out_from_training() -> None:
    """No training or validation draw can use an AGC window or a synthetic seed that a test scenario can draw."""
    test_agc, test_seeds = [], []
    for name in TEST_SET:
        sig = load_scenario(name).randomize.signal
        if sig.agc_offset_s:
            test_agc.append(sig.agc_offset_s)
        if sig.synthetic_seed:
            test_seeds.append(sig.synthetic_seed)
    assert test_agc and test_seeds
    for name in (n for n in SHIPPED if n.startswith(("train_", "val_"))):
        s = load_scenario(name)
        sig = s.randomize.signal
        window_end = sig.agc_offset_s[1] + s.episode_s - s.reference.signal_start_s
        assert window_end <= min(lo for lo, _ in test_agc), name
        assert all(sig.synthetic_seed[1] < lo for lo, _ in test_seeds), name


def test_field_conditions_reach_the_drawn_scenario() -> None:
    turn = load_scenario("test_field_turn").draw(np.random.default_rng(3))
    assert turn.wind.turns and 10.0 <= turn.wind.direction_change_deg <= 25.0
    assert 200.0 <= turn.wind.direction_change_start_s <= 400.0
    out = load_scenario("test_field_outage").draw(np.random.default_rng(3))
    assert out.outage.turbine in range(6) and 200.0 <= out.outage.time_s <= 450.0
    scada = load_scenario("test_field_scada")
    assert (scada.measurement.setpoint_period_s, scada.measurement.scada_delay_s, scada.measurement.scada_noise) == (
        4.0, 1.0, 0.02)
    hr = load_scenario("test_field_hornsrev")
    assert hr.n_turbines == 80 and not hr.layout.is_grid


def test_field_blocks_are_strict(tmp_path: Path) -> None:
    data = _paper_dict()
    data["outage"] = {"turbine": 12, "time_s": 10.0}
    with pytest.raises(ValueError, match="outage.turbine: must be < 9"):
        load_scenario(_write(tmp_path, data))
    data["outage"] = {"turbine": 1, "time": 10.0}
    with pytest.raises(ValueError, match="outage.time: unknown key"):
        load_scenario(_write(tmp_path, data))
    del data["outage"]
    data["measurement"] = {"scada_noise": 2.0}
    with pytest.raises(ValueError, match="measurement.scada_noise: must be within"):
        load_scenario(_write(tmp_path, data))


# --------------------------------------------------------------------------- reference


def test_paper_reference_before_and_after_the_signal_starts() -> None:
    s = load_scenario("paper_12.75")
    total = 9 * 5e6
    before = np.arange(0.0, 300.0, 0.1)
    np.testing.assert_array_equal(s.farm_reference_w(before), 0.5 * total)
    t_rec, r_rec = agc_record()
    after = 300.0 + t_rec[t_rec <= 700.0]
    expected = total * (0.5 + 0.2 * r_rec[t_rec <= 700.0])
    np.testing.assert_allclose(s.farm_reference_w(after, 9, 5e6), expected, rtol=1e-12)
    whole = s.farm_reference_w(np.arange(0.0, 1000.0, 0.1))
    assert whole.max() <= 0.7 * total * (1 + 1e-12)
    assert whole.max() >= 0.69 * total  # the paper's segment does reach about 70 %


def test_reference_shapes_defaults_and_clipping() -> None:
    s = load_scenario("paper_13")
    assert np.shape(s.farm_reference_w(10.0)) == ()
    assert float(s.farm_reference_w(10.0)) == 0.5 * 9 * RATED_POWER_W
    assert s.farm_reference_w(np.zeros((2, 3)), n_turbines=4).shape == (2, 3)
    high = s.with_overrides(base_fraction=0.95, amplitude_fraction=0.5, signal={"kind": "constant", "level": 1.0})
    assert float(high.farm_reference_w(500.0)) == 9 * RATED_POWER_W
    low = s.with_overrides(base_fraction=0.1, amplitude_fraction=0.5, signal={"kind": "constant", "level": -1.0})
    assert float(low.farm_reference_w(500.0)) == 0.0


# --------------------------------------------------------------------------- strict loading


@pytest.mark.parametrize(
    "dotted, value, match",
    [
        ("colour", "red", r"colour: unknown key"),
        ("wind.gusts", 1.0, r"wind\.gusts: unknown key"),
        ("reference.signal.period_s", 5, r"reference\.signal: signal kind 'agc': period_s: unknown key"),
        ("wind.turbulence_intensity", ..., r"wind\.turbulence_intensity: missing key"),
        ("episode_s", ..., r"episode_s: missing key"),
        ("reference", ..., r"reference: missing key"),
        ("wind.wind_speed_m_s", float("nan"), r"wind\.wind_speed_m_s: must be finite"),
        ("wind.wind_speed_m_s", float("inf"), r"wind\.wind_speed_m_s: must be finite"),
        ("wind.wind_speed_m_s", 40, r"wind\.wind_speed_m_s: must be within \[3, 25\] m/s .*got 40"),
        ("wind.wind_speed_m_s", 2.0, r"wind\.wind_speed_m_s: must be within \[3, 25\] m/s"),
        ("wind.wind_speed_m_s", "12", r"wind\.wind_speed_m_s: must be a number, got str"),
        ("wind.wind_speed_m_s", True, r"wind\.wind_speed_m_s: must be a number, got bool"),
        ("wind.turbulence_intensity", 8.0, r"wind\.turbulence_intensity: must be within \[0, 0\.5\]"),
        ("wind.turbulence_intensity", -0.01, r"wind\.turbulence_intensity: must be within"),
        ("wind.wind_direction_deg", 360.0, r"wind\.wind_direction_deg: must be within \[0, 360\)"),
        ("layout.spacing_d", -5.0, r"layout\.spacing_d: must be > 0"),
        ("layout.spacing_d", 0.0, r"layout\.spacing_d: must be > 0"),
        ("layout.rows", 0, r"layout\.rows: must be >= 1"),
        ("layout.cols", 2.0, r"layout\.cols: must be an integer"),
        ("layout.turbine_xy_m", [[0, 0]], r"layout\.rows: give either rows, cols and spacing_d or turbine_xy_m"),
        ("layout", {"turbine_xy_m": [[0, 0], [630, 0], [0, 0]]}, r"layout\.turbine_xy_m: turbines 0 and 2 are at the same point"),
        ("layout", {"turbine_xy_m": [[0, 0, 0]]}, r"layout\.turbine_xy_m\[0\]: must be an \[x, y\] pair"),
        ("layout", {"turbine_xy_m": []}, r"layout\.turbine_xy_m: must be a non-empty list"),
        ("layout", {"turbine_xy_m": [[0, "a"]]}, r"layout\.turbine_xy_m\[0\]\[1\]: must be a number"),
        ("layout", {"rows": 3, "cols": 3}, r"layout\.spacing_d: missing key"),
        ("episode_s", 0.0, r"episode_s: must be > 0"),
        ("episode_s", 300.0, r"eval_start_s: must be within \[0, episode_s = 300\)"),
        ("episode_s", 1000.05, r"episode_s: must be a whole number of control steps"),
        ("eval_start_s", 1000.0, r"eval_start_s: must be within \[0, episode_s = 1000\)"),
        ("control_dt_s", 0.0, r"control_dt_s: must be > 0"),
        ("control_dt_s", -0.1, r"control_dt_s: must be > 0"),
        ("version", 2, r"version: unsupported file format version 2 \(supported: 1\)"),
        ("reference.base_fraction", 1.5, r"reference\.base_fraction: must be within \[0, 1\]"),
        ("reference.signal_start_s", -1.0, r"reference\.signal_start_s: must be >= 0"),
        ("reference.signal", {"kind": "noise"}, r"reference\.signal: .*unknown kind 'noise'"),
        ("reference.signal", {"kind": "agc", "offset_s": float("nan")}, r"reference\.signal: .*offset_s: must be finite"),
        ("wind", [1, 2], r"wind: must be a mapping"),
        ("name", 5, r"name: must be a string"),
    ],
)
def test_strict_loading_names_the_field(tmp_path: Path, dotted: str, value: Any, match: str) -> None:
    path = _write(tmp_path, _edit(_paper_dict(), dotted, value))
    with pytest.raises(ValueError, match=r"^scenario '[^']+': " + match):
        load_scenario(path)


@pytest.mark.parametrize(
    "dotted, value, match",
    [
        ("randomize", {"wind_speed_m_s": [10, 30]}, r"randomize\.wind_speed_m_s: must be within \[3, 25\]"),
        ("randomize", {"wind_speed_m_s": [16, 10]}, r"randomize\.wind_speed_m_s: low must be <= high"),
        ("randomize", {"wind_speed_m_s": 12}, r"randomize\.wind_speed_m_s: must be a \[low, high\] list"),
        ("randomize", {"rows": [2, 4]}, r"randomize\.rows: unknown key"),
        ("randomize", {}, r"randomize: must randomise at least one field"),
        ("randomize", {"signal": {"kinds": ["agc"]}}, r"randomize\.signal\.agc_offset_s: needed"),
        ("randomize", {"signal": {"kinds": ["steps"]}}, r"randomize\.signal\.kinds: unknown name 'steps'"),
        (
            "randomize",
            {"signal": {"kinds": ["agc"], "agc_offset_s": [0, 3000]}},
            r"randomize\.signal\.agc_offset_s: must be within \[0, 2400\]",
        ),
        (
            "randomize",
            {"signal": {"kinds": ["synthetic"], "synthetic_styles": ["fast"], "synthetic_seed": [0.5, 9]}},
            r"randomize\.signal\.synthetic_seed\[0\]: must be an integer",
        ),
    ],
)
def test_strict_randomize_block(tmp_path: Path, dotted: str, value: Any, match: str) -> None:
    path = _write(tmp_path, _edit(_paper_dict(), dotted, value))
    with pytest.raises(ValueError, match=r"^scenario '[^']+': " + match):
        load_scenario(path)


def test_duplicate_yaml_keys_are_refused(tmp_path: Path) -> None:
    text = (scenarios_dir() / "paper_13.yaml").read_text().replace(
        "control_dt_s: 0.1", "control_dt_s: 0.1\ncontrol_dt_s: 0.2"
    )
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match="duplicate key 'control_dt_s'"):
        load_scenario(path)


def test_yaml_tags_are_not_executed(tmp_path: Path) -> None:
    path = tmp_path / "evil.yaml"
    path.write_text("!!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_scenario(path)


def test_unknown_scenario_name_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown scenario 'paper_99'; known scenarios: .*paper_12\.75.*test_easy_4x2"):
        load_scenario("paper_99")


def test_missing_scenario_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read it"):
        load_scenario(tmp_path / "nope.yaml")


def test_a_shipped_file_must_carry_its_own_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _write(tmp_path, _edit(_paper_dict(), "name", "other"), "mine.yaml")
    monkeypatch.setattr("apc_env.scenario.scenarios_dir", lambda: tmp_path)
    with pytest.raises(ValueError, match="name: must equal the file name 'mine'"):
        load_scenario("mine")


def test_csv_signal_path_is_relative_to_the_scenario_file(tmp_path: Path) -> None:
    (tmp_path / "ref.csv").write_text("time_s,r\n0,0\n100,1\n")
    data = _edit(_paper_dict(), "reference.signal", {"kind": "csv", "path": "ref.csv"})
    s = load_scenario(_write(tmp_path, data))
    assert float(s.farm_reference_w(350.0)) == pytest.approx(9 * 5e6 * (0.5 + 0.2 * 0.5))


def test_explicit_layout(tmp_path: Path) -> None:
    data = _edit(_paper_dict(), "layout", {"turbine_xy_m": [[0, 0], [630, 10], [1260, -10]]})
    s = load_scenario(_write(tmp_path, data))
    assert s.n_turbines == 3 and not s.layout.is_grid
    np.testing.assert_array_equal(s.layout.xy_m(), [[0, 0], [630, 10], [1260, -10]])
    assert Scenario.from_dict(s.to_dict()) == s


# --------------------------------------------------------------------------- overrides


def test_overrides_replace_fields() -> None:
    s = load_scenario(
        "paper_12.75",
        wind_speed_m_s=13,
        wind_direction_deg=265.0,
        turbulence_intensity=0.06,
        fluctuation_intensity=0.02,
        rows=2,
        cols=4,
        spacing_d=7.0,
        episode_s=500.0,
    )
    assert (s.wind.wind_speed_m_s, s.wind.wind_direction_deg) == (13.0, 265.0)
    assert (s.wind.turbulence_intensity, s.wind.fluctuation_intensity) == (0.06, 0.02)
    assert (s.n_turbines, s.n_steps) == (8, 5000)
    np.testing.assert_allclose(s.layout.xy_m()[5], [7 * 126.0, 7 * 126.0])
    assert load_scenario("paper_12.75", wind_speed_m_s=None) == load_scenario("paper_12.75")
    assert set(OVERRIDE_KEYS) >= {
        "wind_speed_m_s", "wind_direction_deg", "turbulence_intensity", "rows", "cols", "spacing_d", "episode_s",
        "fluctuation_intensity",
    }


def test_unknown_override_is_named() -> None:
    """Python's wording and type for an unknown keyword (clients that probe keywords rely on it)."""
    with pytest.raises(ValueError, match=r"unexpected keyword argument 'wind_speed', not a scenario override") as err:
        load_scenario("paper_13", wind_speed=12.0)
    assert isinstance(err.value, TypeError) and "wind_speed_m_s" in str(err.value)


@pytest.mark.parametrize(
    "override, match",
    [
        ({"wind_speed_m_s": 30.0}, r"wind\.wind_speed_m_s: must be within \[3, 25\]"),
        ({"spacing_d": -1.0}, r"layout\.spacing_d: must be > 0"),
        ({"rows": 0}, r"layout\.rows: must be >= 1"),
        ({"episode_s": 200.0}, r"eval_start_s: must be within \[0, episode_s = 200\)"),
        ({"signal": {"kind": "agc", "lag": 1}}, r"reference\.signal: .*lag: unknown key"),
    ],
)
def test_bad_override_values_name_the_field(override: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=r"^scenario 'paper_13': " + match):
        load_scenario("paper_13", **override)


def test_overriding_a_randomised_field_fixes_it() -> None:
    s = load_scenario("train_3x3", wind_speed_m_s=12.0, signal={"kind": "agc", "offset_s": 100.0})
    assert s.randomize is not None and s.randomize.wind_speed_m_s is None and s.randomize.signal is None
    drawn = s.draw(np.random.default_rng(0))
    assert drawn.wind.wind_speed_m_s == 12.0 and drawn.reference.signal == AgcSignal(100.0)


def test_grid_override_of_an_explicit_layout(tmp_path: Path) -> None:
    data = _edit(_paper_dict(), "layout", {"turbine_xy_m": [[0, 0], [630, 0]]})
    s = load_scenario(_write(tmp_path, data))
    with pytest.raises(ValueError, match=r"layout\.cols: needed: on an explicit turbine_xy_m layout"):
        s.with_overrides(rows=3)
    assert s.with_overrides(rows=1, cols=3, spacing_d=5.0).n_turbines == 3
    assert load_scenario("paper_13", turbine_xy_m=[[0, 0], [1, 1]]).n_turbines == 2


def test_load_scenario_from_a_dict() -> None:
    assert load_scenario(load_scenario("test_easy_4x2").to_dict()) == load_scenario("test_easy_4x2")


# --------------------------------------------------------------------------- draws


def test_draw_is_deterministic_for_a_seed() -> None:
    s = load_scenario("train_3x3")
    a = [s.draw(np.random.default_rng(5)) for _ in range(2)]
    assert a[0] == a[1]
    assert s.draw(np.random.default_rng(6)) != a[0]
    rng1, rng2 = np.random.default_rng(9), np.random.default_rng(9)
    assert [s.draw(rng1) for _ in range(5)] == [s.draw(rng2) for _ in range(5)]


def test_draw_leaves_the_global_rng_alone() -> None:
    np.random.seed(1)
    before = np.random.get_state()[1].copy()
    load_scenario("train_3x3").draw(np.random.default_rng(0))
    np.testing.assert_array_equal(np.random.get_state()[1], before)


@pytest.mark.parametrize("name", ["train_3x3", "train_3x3_short", "train_waked", "train_waked_laminar"])
def test_draws_stay_inside_the_ranges(name: str) -> None:
    s = load_scenario(name)
    r = s.randomize
    assert r is not None
    rng = np.random.default_rng(2024)
    kinds = set()
    for _ in range(300):
        d = s.draw(rng)
        assert d.randomize is None and not d.is_random
        for key, section, (lo, hi) in r.ranges():
            assert lo <= getattr(getattr(d, section), key) <= hi, key
        sig = d.reference.signal
        kinds.add(sig.kind)
        if isinstance(sig, AgcSignal):
            assert r.signal.agc_offset_s[0] <= sig.offset_s <= r.signal.agc_offset_s[1]
        else:
            assert isinstance(sig, SyntheticSignal)
            assert sig.style in r.signal.synthetic_styles
            assert r.signal.synthetic_seed[0] <= sig.seed <= r.signal.synthetic_seed[1]
        assert (d.layout, d.episode_s, d.eval_start_s, d.name) == (s.layout, s.episode_s, s.eval_start_s, s.name)
    assert kinds == {"agc", "synthetic"}
    assert {key for key, _, _ in r.ranges()} == {
        "wind_speed_m_s", "wind_direction_deg", "turbulence_intensity", "fluctuation_intensity",
        "base_fraction", "amplitude_fraction",
    }


def test_draw_of_a_concrete_scenario_is_itself() -> None:
    s = load_scenario("paper_13")
    assert s.draw(np.random.default_rng(0)) is s


def test_training_ranges_match_the_design() -> None:
    r = load_scenario("train_3x3").randomize
    assert r.wind_speed_m_s == (10.0, 16.0) and r.wind_direction_deg == (255.0, 285.0)
    assert r.turbulence_intensity == (0.06, 0.10) and r.fluctuation_intensity == (0.0, 0.05)
    short = load_scenario("train_3x3_short")
    assert (short.episode_s, short.reference.signal_start_s) == (300.0, 60.0)
    waked = load_scenario("train_waked")  # train_3x3_short narrowed to the waked near-rated band
    assert waked.randomize.wind_speed_m_s == (11.6, 13.2) and waked.randomize.wind_direction_deg == (266.0, 274.0)
    assert waked.randomize.turbulence_intensity == short.randomize.turbulence_intensity
    assert waked.randomize.signal == short.randomize.signal and waked.episode_s == short.episode_s
    laminar = load_scenario("train_waked_laminar")  # train_waked with its inflow fluctuations narrowed to 0-2 %
    assert laminar.randomize.fluctuation_intensity == (0.0, 0.02)
    assert dataclasses.replace(laminar.randomize, fluctuation_intensity=waked.randomize.fluctuation_intensity) \
        == waked.randomize
    assert (laminar.episode_s, laminar.reference, laminar.wind) == (waked.episode_s, waked.reference, waked.wind)


# --------------------------------------------------------------------------- packaging


def test_pyproject_ships_every_package_and_the_scenarios() -> None:
    """Packages are listed by hand in pyproject.toml (for the configs mapping): none may be missed."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    on_disk = {
        ".".join(p.parent.relative_to(REPO).parts)
        for top in ("apc_env", "baselines", "agents")
        for p in (REPO / top).rglob("__init__.py")
        if "_configs" not in p.parts
    }
    assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"
    assert config["package-dir"]["apc_env._configs"] == "configs"
    assert "scenarios/*.yaml" in config["package-data"]["apc_env._configs"]
    assert re.fullmatch(r".*configs[/\\]scenarios", str(scenarios_dir()))


def test_feasibility_margin_grows_with_the_wind() -> None:
    """The suite report's margin (steady physics, no policy) orders the paper's four cases as their
    saturation does: 12.25 m/s asks about all the farm can give, 14 m/s leaves a quarter spare."""
    from apc_env.app.suite import feasibility_margin

    margins = [feasibility_margin(load_scenario(n), (0,))[0] for n in ("paper_12.25", "paper_12.75", "paper_13", "paper_14")]
    assert margins == sorted(margins)
    assert -0.05 < margins[0] < 0.02 and margins[-1] > 0.2
