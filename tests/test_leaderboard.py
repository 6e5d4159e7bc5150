"""The leaderboard: files and their keys on a tiny real run, scores and ranking on synthetic tables."""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import types

import numpy as np
import pytest
import yaml

from apc_env.app.leaderboard import RUN_KEYS, check_leaderboard, default_policies, default_scenarios, run_leaderboard
from apc_env.app.results import ROW_KEYS, add_scores, leaderboard_markdown, mean_ci, paired_table, summarize, tier_table
from apc_env.app.specs import parse_spec
from apc_env.evaluation import ENV_ID, META_KEYS
from apc_env.metrics import METRIC_KEYS, SCALAR_METRICS
from apc_env.scenario import load_scenario

# The results JSON: identity, provenance and the metrics by these names.
DESIGN_KEYS = {
    "policy", "scenario", "seed", "env_id", "version", "tier", "group", "suite", "scenario_hash", "score_version",
    "backend", "score", "tracking_rmse_w", "tracking_rmse_pct", "thrust_spread_kn", "saturated_fraction",
    "saturated_fraction_per_turbine", "energy_mwh", "max_abs_error_w", "thrust_del_kn", "pjm_composite",
    "pitch_travel_deg_s",
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory):
    """paper_13 cut to 40 s with the signal from 10 s, as a scenario file named short_13."""
    sc = load_scenario("paper_13", episode_s=40, eval_start_s=10, signal_start_s=10)
    data = sc.to_dict()
    data["name"] = "short_13"
    path = tmp_path_factory.mktemp("scenarios") / "short_13.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.fixture(scope="module")
def tiny_board(tiny_yaml, tmp_path_factory):
    out = tmp_path_factory.mktemp("lb")
    rows = run_leaderboard([tiny_yaml], [0, 1], ["uniform", "ccl"], out, workers=1, progress=False)
    return out, rows


def test_defaults():
    assert default_policies()[:4] == ["uniform", "proportional", "ccl", "ccl_tcl"]
    assert {"prop_ccl", "teq_ccl"} <= set(default_policies())
    scenarios = default_scenarios()
    assert scenarios[:4] == ["paper_12.25", "paper_12.75", "paper_13", "paper_14"]
    groups = {s: load_scenario(s).group for s in scenarios}
    assert set(groups.values()) == {"reproduction", "test"}
    assert [s for s in scenarios if groups[s] == "reproduction"] == scenarios[:4]


def test_rows_returned(tiny_board):
    _, rows = tiny_board
    order = [(r["policy"], r["seed"]) for r in rows]
    assert order == [("uniform", 0), ("uniform", 1), ("ccl", 0), ("ccl", 1), ("ccl_tcl", 0), ("ccl_tcl", 1)]
    for r in rows:
        assert set(ROW_KEYS) <= set(r)
        assert r["scenario"] == "short_13" and r["env_id"] == ENV_ID and r["group"] == "reproduction"
        assert all(math.isfinite(r[m]) for m in SCALAR_METRICS if r[m] is not None)
    ref = [r["score"] for r in rows if r["policy"] == "ccl_tcl"]
    assert sum(ref) / len(ref) == pytest.approx(100.0, abs=1e-9), "the anchor: the reference's mean is 100"


def test_run_jsons_have_the_design_keys(tiny_board):
    out, rows = tiny_board
    for r in rows:
        path = out / "runs" / "short_13" / f"{r['policy']}_seed{r['seed']}.json"
        data = json.loads(path.read_text())
        assert DESIGN_KEYS <= set(data)
        assert set(data) == set(RUN_KEYS) | set(META_KEYS) | {"score"} | set(METRIC_KEYS)  # nothing else
        assert list(data)[:3] == list(RUN_KEYS)
        assert len(data["saturated_fraction_per_turbine"]) == 9
        assert data["tracking_rmse_w"] == r["tracking_rmse_w"] and data["score"] == r["score"]


def test_results_csv(tiny_board):
    out, rows = tiny_board
    with open(out / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 6
    assert list(table[0]) == list(ROW_KEYS)
    assert {"tier", "score", "pjm_composite", "pitch_travel_deg_s", "suite", "scenario_hash"} <= set(table[0])
    assert not any(k.endswith("_per_turbine") for k in table[0])
    for line, r in zip(table, rows):
        assert float(line["tracking_rmse_w"]) == r["tracking_rmse_w"]  # full precision
        assert float(line["score"]) == r["score"]
        assert int(line["seed"]) == r["seed"]


def test_markdown_and_plots(tiny_board):
    out, _ = tiny_board
    md = (out / "leaderboard.md").read_text()
    assert ENV_ID in md and "seeds 0, 1" in md and "score-v1" in md
    assert "### `short_13`" in md and "reproduction group" in md
    body = md.split("### `short_13`")[1]
    assert body.index("`ccl_tcl`") < body.index("`uniform`")
    for name in ("short_13.png", "overview.png"):
        data = (out / "plots" / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seeds"] == [0, 1] and manifest["runs"] == 6
    assert set(manifest["phase_time_s"]) == {"plan", "baselines", "agents", "tables"}
    assert all(t >= 0 for t in manifest["phase_time_s"].values())


def test_jobs_are_one_batch_per_layout_and_length_for_the_policies_of_one_env(monkeypatch):
    """The policies of one env share a job (one batch) per farm layout and episode length, largest first, in
    jobs of at most JOB_BYTES spread evenly; a planner runs alone, one scenario per job."""
    import apc_env.app.leaderboard as lb

    scenarios = ("paper_13", "test_ccl_agc", "test_easy_4x2", "paper_14", "test_tcl_slow", "test_field_5x5")
    pairs = [(p, s) for p in ("uniform", "ccl") for s in scenarios] + [("oracle", "paper_13")]
    jobs = lb.group_jobs(pairs)
    assert sorted(jobs) == sorted([(("uniform", "ccl"), g) for g in (
        ("paper_13", "paper_14"), ("test_ccl_agc", "test_tcl_slow"), ("test_easy_4x2",), ("test_field_5x5",))]
        + [(("oracle",), ("paper_13",))])  # the privileged observation: another env
    assert jobs[0][1] == ("paper_13", "paper_14")  # 2 policies x 2 x 10,000 steps x 9 turbines: the largest
    monkeypatch.setattr(lb, "JOB_BYTES", 1)  # one policy per job
    assert sorted(lb.group_jobs(pairs[:2])) == [(("uniform",), ("paper_13",)), (("uniform",), ("test_ccl_agc",))]
    one_job = lb.evaluation_nbytes(lb.load_scenario("test_field_5x5"), 5)
    monkeypatch.setattr(lb, "JOB_BYTES", 2 * one_job)
    five = ("uniform", "ccl", "ccl_tcl", "teq_ccl", "dec_ccl")
    assert lb.group_jobs([(p, "test_field_5x5") for p in five]) == [
        (("uniform", "ccl"), ("test_field_5x5",)), (("ccl_tcl", "teq_ccl"), ("test_field_5x5",)),
        (("dec_ccl",), ("test_field_5x5",))]
    # a planner draws its random candidates for the batch as a whole: alone, one scenario per job
    assert sorted(g for p, g in lb.group_jobs([("search", s) for s in ("paper_13", "paper_14")])) == [
        ("paper_13",), ("paper_14",)]


def test_worker_processes_give_the_same_numbers(tiny_yaml, tiny_board, tmp_path):
    _, rows = tiny_board
    pooled = run_leaderboard([tiny_yaml], [0, 1], ["uniform", "ccl"], tmp_path, workers=2, progress=False)
    assert pooled == rows


def test_labelled_agents(tiny_yaml, tmp_path, monkeypatch):
    """Two saved agents whose run folders have the same name need labels; a label names the agent's runs."""
    from baselines import make_baseline

    fake = types.ModuleType("agents.loading")
    fake.load_policy = lambda path, layout: make_baseline("ccl", layout)  # stands in for a trained model
    fake.policy_info = lambda path: {"algo": "ppo-ma", "action_mode": "absolute", "env_action_mode": "demand",
                                     "env_kwargs": {"version": 1}, "n_turbines": None, "env_id": ENV_ID}
    monkeypatch.setitem(sys.modules, "agents.loading", fake)
    a, b = tmp_path / "x" / "run" / "model", tmp_path / "y" / "run" / "model"
    for p in (a, b):
        p.mkdir(parents=True)
    assert (parse_spec(f"ppo={a}").name, parse_spec(f"ppo={a}").path) == ("ppo", str(a))
    assert parse_spec(str(a)).name == "run" and parse_spec(str(a.parent)).name == "run"  # named after the run folder
    with pytest.raises(ValueError, match="unknown policy"):
        parse_spec("ppo=nowhere")
    with pytest.raises(ValueError, match="not a plain name"):
        parse_spec(f"../../x={a}")
    with pytest.raises(ValueError, match="label them NAME=PATH"):
        run_leaderboard([tiny_yaml], [0], [str(a), str(b)], tmp_path / "lb", workers=1, progress=False)
    rows = run_leaderboard([tiny_yaml], [0], ["uniform", f"ppo={a}", f"sac={b}"], tmp_path / "lb", workers=1,
                           progress=False)
    assert [r["policy"] for r in rows] == ["uniform", "ppo", "sac", "ccl_tcl"]
    assert (tmp_path / "lb" / "runs" / "short_13" / "ppo_seed0.json").is_file()


def test_bad_inputs_fail_before_running(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        run_leaderboard(["nope"], [0], ["uniform"], tmp_path, workers=1, progress=False)
    with pytest.raises(ValueError, match="unknown policy"):
        run_leaderboard(["paper_13"], [0], ["nope"], tmp_path, workers=1, progress=False)
    with pytest.raises(ValueError, match="distinct"):
        run_leaderboard(["paper_13"], [0, 0], ["uniform"], tmp_path, workers=1, progress=False)
    assert not (tmp_path / "results.csv").exists()


# --------------------------------------------------------------------------- synthetic tables


def synthetic_rows(table, tier="easy", group="test"):
    """Rows from {scenario: {policy: [thrust spread per seed]}}, every other load equal to the reference's."""
    rows = []
    for sc, by_policy in table.items():
        for p, values in by_policy.items():
            for seed, v in enumerate(values):
                row = {"policy": p, "scenario": sc, "seed": seed, "env_id": ENV_ID, "version": "0", "tier": tier,
                       "group": group}
                row.update({m: 1.0 for m in SCALAR_METRICS})
                row.update(thrust_spread_kn=v, tracking_mae_pct=0.001, tracking_1min_max_pct=0.01)
                rows.append(row)
    return rows


TABLE = {
    "A": {"ccl_tcl": [19.0, 21.0], "better": [9.0, 11.0], "worse": [38.0, 42.0]},
    "B": {"ccl_tcl": [10.0, 10.0], "better": [4.0, 4.5], "worse": [10.0, 10.0]},
}


def test_scores_are_anchored_on_the_reference():
    rows = add_scores(synthetic_rows(TABLE))
    by = {(r["scenario"], r["policy"], r["seed"]): r["score"] for r in rows}
    assert by[("B", "ccl_tcl", 0)] == by[("B", "ccl_tcl", 1)] == 100.0
    assert (by[("A", "ccl_tcl", 0)] + by[("A", "ccl_tcl", 1)]) / 2 == pytest.approx(100.0)
    # weight 1/2 on the spread, floor 1 kN, against the reference's mean log over the seeds
    anchor = (math.log(20.0) + math.log(22.0)) / 2
    assert by[("A", "better", 0)] == pytest.approx(100 - 50 * (math.log(10.0) - anchor))
    assert by[("A", "worse", 1)] == pytest.approx(100 - 50 * (math.log(43.0) - anchor))
    missing = add_scores(synthetic_rows({"C": {"better": [1.0]}}))
    assert missing[0]["score"] is None


def test_summarize_means_and_t_intervals():
    summary = summarize(add_scores(synthetic_rows(TABLE)))
    a = next(s for s in summary if s["scenario"] == "A" and s["policy"] == "better")
    assert a["n_seeds"] == 2 and a["thrust_spread_kn_mean"] == 10.0 and a["gate_passed"] == 1.0
    # 95 % t interval with one degree of freedom: 12.706 * s / sqrt(2)
    assert a["thrust_spread_kn_ci"] == pytest.approx(12.7062 * math.sqrt(2.0) / math.sqrt(2.0), rel=1e-4)
    mean, half = mean_ci(np.array([3.0]))
    assert mean == 3.0 and math.isnan(half)


def test_tier_table_bootstrap_brackets_the_mean():
    rows = add_scores(synthetic_rows(TABLE))
    table = tier_table(rows)
    mean, lo, hi = table["better"]["overall"]
    assert lo <= mean <= hi and mean > 100.0
    mean, lo, hi = table["ccl_tcl"]["easy"]
    assert mean == pytest.approx(100.0) and lo <= mean <= hi
    assert tier_table(rows, group="validation") == {}


def test_paired_table_is_the_difference_on_the_same_runs():
    rows = add_scores(synthetic_rows(TABLE))
    paired = paired_table(rows)
    assert "ccl_tcl" not in paired
    by = {(r["policy"], r["scenario"], r["seed"]): r["score"] for r in rows}
    diffs = [by[(p, s, k)] - by[("ccl_tcl", s, k)] for (p, s, k) in by if p == "better"]
    mean, lo, hi = paired["better"]["overall"]
    assert mean == pytest.approx(np.mean(diffs)) and lo <= mean <= hi
    shifted = [{**r, "score": r["score"] + 7.0} if r["policy"] == "worse" else r for r in rows]
    moved = paired_table(shifted)["worse"]["overall"]
    assert moved == pytest.approx(tuple(v + 7.0 for v in paired["worse"]["overall"]))


def test_markdown_ranks_by_score_and_sets_privileged_apart():
    rows = add_scores(synthetic_rows(TABLE))
    md = leaderboard_markdown(rows, seeds=[0, 1], privileged={"better"})
    tiers = md.split("## The primary score on the held-out test set")[1].split("Paired with")[0]
    names = [line.split("|")[2].strip() for line in tiers.splitlines() if line.startswith("| ") and "`" in line]
    assert names == ["`ccl_tcl`", "`worse`", "`better` (privileged)"]
    ranks = [line.split("|")[1].strip() for line in tiers.splitlines() if line.startswith("| ") and "`" in line]
    assert ranks == ["1", "2", "—"]
    b = md.split("### `B`")[1]
    assert "100.0 ± 0.0" in b


def test_agent_that_cannot_act_on_a_layout_is_listed_not_run(tiny_yaml, tmp_path, monkeypatch):
    from baselines import make_baseline

    fake = types.ModuleType("agents.loading")
    fake.load_policy = lambda path, layout: make_baseline("ccl", layout)
    fake.policy_info = lambda path: {"algo": "ppo", "action_mode": "absolute", "n_turbines": 4, "env_id": ENV_ID}
    monkeypatch.setitem(sys.modules, "agents.loading", fake)
    agent = tmp_path / "four"
    agent.mkdir()
    rows = run_leaderboard([tiny_yaml], [0], ["uniform", str(agent)], tmp_path / "lb", workers=1, progress=False)
    assert [r["policy"] for r in rows] == ["uniform", "ccl_tcl"]
    text = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "## Not run" in text and "for 4 turbines cannot act on" in text


# --------------------------------------------------------------------------- the output folder, resume, Ctrl-C


def test_a_used_folder_is_refused_unless_resume_or_force(tiny_yaml, tiny_board, tmp_path):
    out, rows = tiny_board
    used = tmp_path / "lb"
    shutil.copytree(out, used)
    stale = used / "runs" / "short_13" / "proportional_seed7.json"
    stale.write_text("{}")
    (used / "plots" / "old_scenario.png").write_bytes(PNG_MAGIC)
    (used / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="is not empty .* add --resume .* --force"):
        run_leaderboard([tiny_yaml], [0, 1], ["uniform", "ccl"], used, workers=1, progress=False)
    again = run_leaderboard([tiny_yaml], [0, 1], ["uniform", "ccl"], used, workers=1, progress=False, force=True)
    assert again == rows
    assert not stale.exists() and not (used / "plots" / "old_scenario.png").exists()
    assert (used / "notes.txt").read_text() == "mine"  # not the leaderboard's: kept
    assert sorted(p.name for p in (used / "runs" / "short_13").iterdir()) == sorted(
        f"{p}_seed{s}.json" for p in ("uniform", "ccl", "ccl_tcl") for s in (0, 1))


def test_resume_runs_only_what_is_missing(tiny_yaml, tiny_board, tmp_path, monkeypatch):
    import apc_env.app.leaderboard as lb

    out, rows = tiny_board
    part = tmp_path / "lb"
    shutil.copytree(out, part)
    for name in ("results.csv", "leaderboard.md"):
        (part / name).unlink()
    (part / "runs" / "short_13" / "ccl_seed1.json").unlink()  # the ccl pair is unfinished
    calls = []
    real = lb._evaluate_group
    monkeypatch.setattr(lb, "_evaluate_group", lambda p, group, seeds: calls.append(p) or real(p, group, seeds))
    with pytest.raises(ValueError, match="was started with seeds"):
        run_leaderboard([tiny_yaml], [0, 1, 2], ["uniform", "ccl"], part, workers=1, progress=False, resume=True)
    resumed = run_leaderboard([tiny_yaml], [0, 1], ["uniform", "ccl"], part, workers=1, progress=False, resume=True)
    assert calls == [("ccl",)] and resumed == rows  # only the unfinished pair ran
    for name in ("results.csv", "leaderboard.md"):
        assert (part / name).read_text() == (out / name).read_text()
    bad = part / "runs" / "short_13" / "uniform_seed0.json"
    saved = bad.read_text()
    bad.write_text(saved.replace('"seed": 0', '"seed": 5'))
    with pytest.raises(ValueError, match="uniform_seed0.json is not a result of this leaderboard"):
        check_leaderboard([tiny_yaml], [0, 1], ["uniform", "ccl"], part, workers=1, resume=True)
    bad.write_text(saved)
    with pytest.raises(ValueError, match="holds no leaderboard to resume"):
        run_leaderboard([tiny_yaml], [0, 1], ["uniform"], tmp_path / "new", workers=1, progress=False, resume=True)


def test_names_that_are_not_plain_never_become_paths(tiny_yaml, tmp_path):
    sc = load_scenario(tiny_yaml)
    data = sc.to_dict()
    data["name"] = "../../escaped"
    evil = tmp_path / "evil.yaml"
    evil.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="scenario name '../../escaped' is not a plain name"):
        run_leaderboard([str(evil)], [0], ["uniform"], tmp_path / "lb", workers=1, progress=False)
    assert not (tmp_path / "lb").exists() and not (tmp_path.parent / "escaped").exists()
