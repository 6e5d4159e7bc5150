"""The headroom table, the Pareto points and the committed on-request rows (apc_env.app.results, apc_env.app.readme)."""

from __future__ import annotations

import pytest

from apc_env.app.readme import committed_rows, read_results_csv
from apc_env.app.results import ceiling_markdown, headroom_markdown, headroom_table, pareto_points, write_results_csv

TIERS = {"s_easy": "easy", "s_field": "field"}
BASELINES = {"ccl_tcl", "teq", "prop", "search"}


def _rows(offsets: dict[str, float]) -> list[dict]:
    """Runs of each policy on two scenarios x 3 seeds: the score is teq's plus the policy's offset."""
    rows = []
    for sc, tier in TIERS.items():
        for seed in range(3):
            base = 150.0 + 3.0 * seed + (10.0 if tier == "field" else 0.0)
            for policy, off in offsets.items():
                rows.append({"policy": policy, "scenario": sc, "seed": seed, "tier": tier, "group": "test",
                             "score": base + off, "tracking_rmse_w": 1e3 * (1 + off % 7), "thrust_spread_kn": 20.0 - off})
    return rows


def test_headroom_pairs_the_ceiling_and_the_best_agent_with_the_best_baseline():
    rows = _rows({"ccl_tcl": -50.0, "prop": -20.0, "teq": 0.0, "search": 6.0, "agent_a": 1.5, "agent_b": -3.0})
    table = {e["tier"]: e for e in headroom_table(rows, "test", BASELINES, privileged={"search"})}
    assert list(table) == ["easy", "field", "overall"]
    for e in table.values():
        assert e["best"] == "teq" and e["agent"] == "agent_a"
        assert e["ceiling"] == pytest.approx((6.0, 6.0, 6.0)) and e["agent_gain"] == pytest.approx((1.5, 1.5, 1.5))
    text = "\n".join(headroom_markdown(rows, "test", BASELINES, privileged={"search"}))
    assert "| easy | `teq` (153.0) | +6.0 [+6.0, +6.0] | `agent_a` | +1.5 [+1.5, +1.5] | 25 % |" in text


def test_the_ceiling_table_pairs_it_with_every_non_privileged_policy():
    """Closest first; a policy the ceiling does not clear in some tier is flagged; the other privileged ones are left out."""
    rows = _rows({"ccl_tcl": -50.0, "teq": 0.0, "search": 6.0, "agent_a": 1.5, "oracle": 2.0})
    rows += [{**r, "policy": "close", "score": r["score"] + (7.0 if r["tier"] == "field" else 0.0)}
             for r in _rows({"search": 6.0})]
    lines = ceiling_markdown(rows, "test", privileged={"search", "oracle"})
    body = [line.split(" | ")[0].strip("| `") for line in lines[2:]]
    assert body == ["close", "agent_a", "teq", "ccl_tcl"]
    assert lines[2] == "| `close` | +0.0 [+0.0, +0.0] | -7.0 [-7.0, -7.0] | -3.5 [-3.5, -3.5] | **no** |"
    assert lines[3] == "| `agent_a` | +4.5 [+4.5, +4.5] | +4.5 [+4.5, +4.5] | +4.5 [+4.5, +4.5] | yes |"
    assert ceiling_markdown(_rows({"teq": 0.0}), "test") == []


def test_headroom_without_a_ceiling_or_agents_says_so():
    rows = _rows({"ccl_tcl": -50.0, "teq": 0.0})
    e = headroom_table(rows, "test", BASELINES)[0]
    assert e["ceiling"] is None and e["agent"] is None
    assert "| easy | `teq` (153.0) | — | — | — | — |" in "\n".join(headroom_markdown(rows, "test", BASELINES))


def test_pareto_front_is_the_policies_no_other_beats_on_both_axes():
    rows = []
    for policy, (x, y) in {"a": (1.0, 10.0), "b": (2.0, 5.0), "c": (3.0, 6.0), "d": (0.5, 20.0), "e": (1.0, 12.0)}.items():
        rows.append({"policy": policy, "scenario": "s", "seed": 0, "tier": "easy", "group": "test",
                     "tracking_rmse_w": x, "thrust_spread_kn": y})
    points = pareto_points(rows)
    assert set(points) == {"easy", "overall"}
    front = {p["policy"] for p in points["easy"] if p["front"]}
    assert front == {"a", "b", "d"}  # c is beaten by b on both, e by a on both


def test_on_request_rows_are_read_beside_the_committed_ones(tmp_path):
    main = _rows({"ccl_tcl": -50.0, "teq": 0.0})
    extra = _rows({"ccl_tcl": -50.0, "search": 6.0})
    for r in main + extra:
        r.update({"scenario_hash": "h", "suite": "s", "env_id": "e", "score_version": "v", "tracking_mae_pct": 0.01,
                  "thrust_del_kn": 30.0, "pitch_travel_deg_s": 0.1, "tracking_1min_max_pct": 0.1})
    write_results_csv(main, tmp_path / "leaderboard.csv")
    write_results_csv(extra, tmp_path / "ceiling.csv")
    rows = committed_rows("leaderboard.csv", tmp_path)
    assert sorted({r["policy"] for r in rows}) == ["ccl_tcl", "search", "teq"]
    assert len(rows) == len(main) + len(extra) // 2  # the companion's reference runs are the main CSV's
    extra[0]["scenario_hash"] = "other"  # another scenario: not the same experiment
    write_results_csv(extra, tmp_path / "ceiling.csv")
    with pytest.raises(ValueError, match="ceiling.csv: its ccl_tcl run on s_easy seed 0 is not of leaderboard.csv's"):
        committed_rows("leaderboard.csv", tmp_path)
    assert len(read_results_csv(tmp_path / "leaderboard.csv")) == len(main)
