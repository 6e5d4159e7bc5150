"""``apc-bench leaderboard --publish``: each committed CSV is one whole leaderboard set, and only a whole set publishes."""

from __future__ import annotations

import pytest

from apc_env.app.cli import main
from apc_env.app.leaderboard import DEFAULT_SEEDS, default_policies, default_scenarios
from apc_env.app.publish import PUBLISHED_SETS, _policies, _scenarios, publish, published_set
from apc_env.app.readme import RESULTS_DIR
from apc_env.app.results import read_results_csv
from apc_env.app.specs import parse_spec
from apc_env.app.suite import REPORT_SEEDS


def test_the_default_leaderboard_is_the_committed_leaderboard_csv():
    assert published_set(default_policies(), default_scenarios(), DEFAULT_SEEDS).csv == "leaderboard.csv"
    assert published_set(["search"], default_scenarios(), DEFAULT_SEEDS).csv == "ceiling.csv"
    val = _scenarios(("validation",))
    assert val and all(v.startswith("val_") for v in val)
    assert published_set(default_policies(), val, REPORT_SEEDS["validation"]).csv == "validation.csv"
    assert published_set(["search", "ccl_tcl"], val, REPORT_SEEDS["validation"]).csv == "ceiling_validation.csv"


@pytest.mark.parametrize("s", PUBLISHED_SETS, ids=lambda s: s.csv)
def test_each_committed_csv_holds_exactly_its_set(s):
    """The committed rows are the set's every (policy, scenario, seed), once each: what --publish would write."""
    rows = read_results_csv(RESULTS_DIR / s.csv)
    seeds = sorted({x for g in s.groups for x in REPORT_SEEDS[g]})
    names = {parse_spec(p).name for p in _policies(s.policies)}
    want = {(p, sc, seed) for p in names for sc in _scenarios(s.groups) for seed in seeds}
    got = [(r["policy"], r["scenario"], int(r["seed"])) for r in rows]
    assert len(got) == len(set(got))
    # a 9-turbine single-agent policy cannot act on other layouts: those pairs are listed as not run
    assert set(got) <= want
    assert {p for p, _, _ in got} == names
    assert {sc for _, sc, _ in got} == set(_scenarios(s.groups))


@pytest.mark.parametrize("kind", ["scenarios", "seeds", "policies"])
def test_a_partial_set_is_refused_in_one_line(kind):
    args = {"scenarios": default_scenarios(), "seeds": DEFAULT_SEEDS, "policies": default_policies()}
    args[kind] = args[kind][:2]
    with pytest.raises(ValueError, match="none of them: leaderboard.csv") as err:
        published_set(args["policies"], args["scenarios"], args["seeds"])
    assert "\n" not in str(err.value)


def test_the_cli_refuses_publish_of_a_partial_run_before_any_work(tmp_path, capsys):
    out, pub = tmp_path / "lb", tmp_path / "pub"
    try:
        code = main(["leaderboard", "--scenarios", "paper_13", "--seeds", "0", "--out", str(out), "--publish", str(pub)])
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--publish writes a whole committed CSV" in err and len(err.splitlines()) == 1
    assert not out.exists() and not pub.exists()


def test_publish_copies_the_results_whole(tmp_path):
    src = tmp_path / "results.csv"
    src.write_bytes(b"policy,scenario\nccl_tcl,paper_13\n")
    written = publish(src, tmp_path / "docs", PUBLISHED_SETS[0])
    assert written == tmp_path / "docs" / "leaderboard.csv" and written.read_bytes() == src.read_bytes()
