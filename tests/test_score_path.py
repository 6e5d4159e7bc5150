"""One scoring path: evaluate(reference=...) scores a run exactly as the leaderboard's add_scores does."""

from __future__ import annotations

import pytest

from apc_env.evaluation import evaluate
from apc_env.scenario import load_scenario
from apc_env.scoring import add_scores
from baselines import make_baseline

SHORT = {"episode_s": 20.0, "eval_start_s": 5.0, "signal_start_s": 5.0}


def _policy(name):
    def factory(layout):
        return make_baseline(name, layout)

    factory.__name__ = name
    return factory


def _rows(results):
    return [{"policy": r.policy, "scenario": r.scenario, **{k: v for k, v in r.metrics.items() if k != "score"}}
            for r in results]


def test_evaluate_scores_as_the_leaderboard_does():
    sc = load_scenario("paper_12.75", **SHORT)
    seeds = (0, 1)
    ref = evaluate(_policy("ccl_tcl"), sc, seeds)
    scored = evaluate(_policy("uniform"), sc, seeds, reference=_policy("ccl_tcl"))
    table = add_scores(_rows(scored) + _rows(ref), reference="ccl_tcl")  # a leaderboard table of both
    assert [r.metrics["score"] for r in scored] == [t["score"] for t in table[:2]]
    assert sum(t["score"] for t in table[2:]) / 2 == pytest.approx(100.0, abs=1e-9)  # the anchor's own mean
    again = evaluate(_policy("uniform"), sc, seeds, reference=ref)  # the reference's runs given, not re-run
    assert [r.metrics for r in again] == [r.metrics for r in scored]


def test_given_reference_runs_must_be_of_the_same_episodes():
    sc = load_scenario("paper_12.75", **SHORT)
    ref = evaluate(_policy("ccl_tcl"), sc, (0,))
    with pytest.raises(ValueError, match=r"reference: no run of seed 1"):
        evaluate(_policy("uniform"), sc, (0, 1), reference=ref)
    other = load_scenario("paper_12.75", **{**SHORT, "wind_speed_m_s": 13.0})
    with pytest.raises(ValueError, match=r"reference: runs of another scenario hash"):
        evaluate(_policy("uniform"), other, (0,), reference=ref)
