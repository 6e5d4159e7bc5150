"""The README's result tables cannot drift: they are what the committed results generate, and the
committed results are what the code produces now."""

from __future__ import annotations

import math

import pytest

from apc_env.app.readme import BLOCKS, PAGES, RESULTS_DIR, blocks_in, generate, read_results_csv
from apc_env.app.results import add_scores
from apc_env.app.specs import parse_spec
from apc_env.evaluation import evaluate
from apc_env.metrics import SCALAR_METRICS


def test_every_generated_table_is_what_the_committed_results_generate():
    seen = set()
    for page in PAGES:
        held = blocks_in(page.read_text())
        seen |= set(held)
        for name, text in held.items():
            assert text == generate(name), f"{page.name} block {name!r} is stale: run python -m apc_env.app.readme"
    assert seen == set(BLOCKS), f"every generated table stands in a page; missing: {sorted(set(BLOCKS) - seen)}"


@pytest.mark.parametrize("scenario", ["test_easy_deep"])
def test_committed_results_match_a_fresh_run(scenario):
    """Re-run two policies of one committed scenario on its seeds: every metric and score as committed."""
    rows = [r for r in read_results_csv(RESULTS_DIR / "leaderboard.csv") if r["scenario"] == scenario]
    seeds = sorted({r["seed"] for r in rows})
    fresh = []
    for policy in ("ccl_tcl", "uniform"):
        fresh += [{**r.meta, "policy": r.policy, "scenario": r.scenario, "seed": r.seed, **r.metrics}
                  for r in evaluate(parse_spec(policy), scenario, seeds)]
    add_scores(fresh)
    committed = {(r["policy"], r["seed"]): r for r in rows}
    for r in fresh:
        old = committed[(r["policy"], r["seed"])]
        assert old["scenario_hash"] == r["scenario_hash"] and old["suite"] == r["suite"]
        for key in ("score", *SCALAR_METRICS):
            a, b = old[key], r[key]
            if a is None or b is None:
                assert a is None and b is None, key
            else:
                assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12), (r["policy"], r["seed"], key, a, b)
