"""The agents report's sample-efficiency table and paired per-tier comparison, on synthetic run folders and
results (no training, no env: milliseconds)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rliable")

from apc_env.app import agents_report as rep  # noqa: E402
from _tiny import tiny_config  # noqa: E402


def _run(folder: Path, seed: int, scores: list[float], every: int = 1000, wall_per_eval: float = 60.0) -> Path:
    """A run folder with a config of ``seed`` and an evaluations.csv of ``scores`` every ``every`` steps."""
    folder.mkdir(parents=True)
    data = yaml.safe_load(tiny_config("ars", folder).read_text())
    block = next(v for k, v in data.items() if isinstance(v, dict))
    block["seed"] = seed
    (folder / "config.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    with (folder / "evaluations.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "env_steps", "wall_s", "score"])
        for i, s in enumerate(scores):
            w.writerow([i * every, i * every, i * wall_per_eval, s])
    return folder


def test_efficiency_reports_first_reach_and_censoring(tmp_path):
    cfg = tmp_path / "cfg"
    _run(cfg / "seed1", 1, [90.0, 110.0, 130.0, 128.0])
    _run(cfg / "seed2", 2, [90.0, 95.0, 126.0, 140.0])
    _run(cfg / "seed3", 3, [90.0, 101.0, 120.0, 124.0])
    data = rep.efficiency([cfg])["cfg"]
    assert data["levels"]["100"]["steps"] == [1000, 2000, 1000]
    assert data["levels"]["100"]["wall_s"] == [60.0, 120.0, 60.0]
    e = data["levels"]["100"]["steps_iqm"]
    assert not e["censored"] and e["reached"] == 3 and e["low"] <= e["iqm"] <= e["high"]
    assert e["iqm"] == pytest.approx(np.mean([1000, 2000, 1000]))  # rliable's IQM of 3 values trims none
    c = data["levels"]["125"]["steps_iqm"]  # seed3 never reached 125: counted at its budget, a lower bound
    assert data["levels"]["125"]["steps"] == [2000, 2000, None] and c["censored"] and c["reached"] == 2
    assert c["iqm"] == pytest.approx(np.mean([2000, 2000, 3000]))
    assert data["levels"]["150"]["steps_iqm"]["reached"] == 0
    text = rep.efficiency_markdown({"cfg": data})
    assert ">= " in text and "(2/3 seeds)" in text and "not reached" in text


def _results(path: Path, rows: list[tuple[str, str, int, str, float]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "scenario", "seed", "tier", "group", "score"])
        for p, s, seed, tier, score in rows:
            w.writerow([p, s, seed, tier, "test", score])
    return path


def test_paired_by_tier_differences_and_gap_closed(tmp_path):
    rows = []
    for sc, tier in (("a", "easy"), ("b", "easy"), ("c", "field")):
        for seed in range(4):
            base = 100.0 + 10 * seed
            rows.append(("base", sc, seed, tier, base))
            rows.append(("ceil", sc, seed, tier, base + 10.0))
            rows.append(("ag_seed1", sc, seed, tier, base + (2.0 if tier == "easy" else -1.0)))
            rows.append(("ag_seed2", sc, seed, tier, base + (4.0 if tier == "easy" else -1.0)))
    table = rep.read_rows(_results(tmp_path / "r.csv", rows))
    out = rep.paired_by_tier(table, ["ag_seed1", "ag_seed2"], "base", ceiling="ceil")
    easy, field, overall = out["easy"], out["field"], out["overall"]
    assert easy["diff"][0] == pytest.approx(3.0) and easy["diff"][1] >= 2.0 and easy["diff"][2] <= 4.0
    assert easy["episodes"] == 2 * 2 * 4 and easy["gap_closed"] == pytest.approx(0.3)
    assert field["diff"] == pytest.approx([-1.0, -1.0, -1.0]) and field["positive_fraction"] == 0.0
    assert overall["diff"][0] == pytest.approx((3.0 * 2 - 1.0) / 3)
    assert "| easy | 2 | 16 | +3.00" in rep.paired_markdown(out, "ag", "base", "ceil")


def test_shifted_conditions_pair_policies_on_the_same_episodes():
    from apc_env.scenario import load_scenario

    cond = rep.parse_condition(["val_easy", "episode_s=20.0", "eval_start_s=5.0", "signal_start_s=2.0",
                                "wind_speed_m_s=17.5"])
    assert cond == ("val_easy", {"episode_s": 20.0, "eval_start_s": 5.0, "signal_start_s": 2.0, "wind_speed_m_s": 17.5})
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        rep.parse_condition(["val_easy", "wind"])
    rows = rep.shifted(["teq_ccl_ff", "teq_ccl"], [cond], [0, 1], base="teq_ccl")
    d = rows[0]["diff"]["teq_ccl_ff"]
    s = rows[0]["scores"]
    assert d[0] == pytest.approx(np.mean(np.array(s["teq_ccl_ff"]) - np.array(s["teq_ccl"])))
    assert "wind_speed_m_s = 17.5" in rep.shifted_markdown(rows, "teq_ccl")
    from apc_env.app.specs import evaluate

    direct = evaluate("teq_ccl_ff", load_scenario(cond[0], **cond[1]), [0, 1])  # the batched runs are evaluate's
    assert s["teq_ccl_ff"] == pytest.approx([r.metrics["score"] for r in direct], rel=1e-12)


def test_feedback_residual_is_the_gain_times_the_thrust_deviation():
    """Zero gain asks for nothing; the residual scales with the gain on the first step (same observations)."""
    from apc_env.scenario import load_scenario

    sc = load_scenario("val_easy", episode_s=3.0, eval_start_s=1.0, signal_start_s=1.0)
    zero = rep.feedback_residual(0.0, [sc], [10000])
    assert np.all(zero[sc] == 0.0)
    a, b = rep.feedback_residual(10.0, [sc], [10000]), rep.feedback_residual(20.0, [sc], [10000])
    n = 9  # the first step's turbines: the same observation for both gains
    np.testing.assert_allclose(b[sc][:n], 2.0 * a[sc][:n], rtol=1e-12)
    assert "| 10 |" in rep.feedback_residual_markdown({10.0: {"val_easy": a[sc]}})


def test_batched_test_rows_score_as_evaluate_does(tmp_path):
    """The batched test path scores a policy as evaluate does on the same episodes, against the reference's rows."""
    from apc_env.app.specs import evaluate
    from apc_env.evaluation import evaluate as evaluate_policy
    from apc_env.scenario import scenarios_dir
    from baselines import make_baseline

    data = yaml.safe_load((scenarios_dir() / "test_ccl_4x2.yaml").read_text())
    data.update(name="tiny_4x2", episode_s=20.0, eval_start_s=5.0)
    data["reference"]["signal_start_s"] = 2.0
    path = tmp_path / "tiny_4x2.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    ref = [{"policy": "ccl_tcl", "scenario": "tiny_4x2", "seed": r.seed, **r.meta, **r.metrics}
           for r in evaluate_policy(lambda layout: make_baseline("ccl_tcl", layout), str(path), [0, 1])]
    ref = [{k: (repr(v) if isinstance(v, float) else v) for k, v in r.items() if not isinstance(v, list)} for r in ref]
    rows = rep.batched_test_rows(["teq_ccl"], [str(path)], [0, 1], ref)
    direct = evaluate("teq_ccl", str(path), [0, 1])
    assert [r["seed"] for r in rows] == [0, 1]
    for row, r in zip(rows, direct):
        assert row["score"] == pytest.approx(r.metrics["score"], rel=1e-12)
