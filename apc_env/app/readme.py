"""The README's and the docs' result tables, generated from committed results so that they cannot drift.

``python -m apc_env.app.readme`` rewrites every block of the pages in :data:`PAGES` (the
README's front page and the documentation's results page) between
``<!-- table:NAME -->`` and ``<!-- /table:NAME -->`` from the results CSVs in
``docs/results/`` (``leaderboard.csv``: the default leaderboard; ``validation.csv``: the
baselines on the validation scenarios; ``ceiling.csv`` and ``ceiling_validation.csv``: the
privileged search on the same scenarios and seeds, run on request and read beside them,
:func:`committed_rows`), with the same functions the leaderboard uses, and
draws the test set's Pareto plots into ``docs/figures/`` (``pareto_*.png``).
``tests/test_readme.py`` checks that the pages hold exactly what this generates, and
re-runs a few committed rows to check that the CSVs still match the code.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..safeio import write_atomic
from .results import ceiling_markdown, read_results_csv, floors_markdown, headroom_markdown, paired_markdown, reproduction_markdown, tier_markdown

__all__ = ["BLOCKS", "FIGURES_DIR", "ON_REQUEST_CSVS", "PAGES", "RESULTS_DIR", "committed_rows", "generate",
           "read_results_csv", "update_pages",
           "update_readme", "write_figures"]

REPO = Path(__file__).resolve().parents[2]
RESULTS_DIR = REPO / "docs" / "results"
PAGES = (REPO / "README.md", REPO / "docs" / "leaderboard.md", REPO / "docs" / "ceiling.md")
"""The pages that hold generated blocks (a block may stand in several)."""

ON_REQUEST_CSVS: dict[str, str] = {"leaderboard.csv": "ceiling.csv", "validation.csv": "ceiling_validation.csv"}
"""The committed rows of the policies the default leaderboard leaves out (the privileged ``search``, run on
request: ``apc-bench leaderboard --policies search``), read beside each results CSV."""


def committed_rows(csv_name: str, folder: str | Path | None = None) -> list[dict[str, Any]]:
    """The rows of a committed results CSV and of its on-request companion (:data:`ON_REQUEST_CSVS`), if
    there is one.

    The companion must be of the same experiment: its reference runs (a leaderboard always runs
    ``ccl_tcl``) on the same scenarios, seeds, scenario hashes, suite, env and score versions as the
    main CSV's (ValueError otherwise). They are dropped and the companion's rows scored again against
    the main CSV's reference runs, so that every score is paired with the same runs. (A run repeated on
    another CPU can differ in the last bits where turbines saturate, so the two are not compared number
    by number.)"""
    folder = Path(RESULTS_DIR if folder is None else folder)
    rows = read_results_csv(folder / csv_name)
    extra = ON_REQUEST_CSVS.get(csv_name)
    if extra is None or not (folder / extra).is_file():
        return rows
    from ..scoring import REFERENCE_POLICY
    from .results import add_scores

    ref = {(r["scenario"], r["seed"]): r for r in rows if r["policy"] == REFERENCE_POLICY}
    have = {(r["policy"], r["scenario"], r["seed"]) for r in rows}
    added = []
    for r in read_results_csv(folder / extra):
        key = (r["scenario"], r["seed"])
        if r["policy"] == REFERENCE_POLICY:
            mine = ref.get(key)
            if mine is None or any(mine[k] != r[k] for k in ("scenario_hash", "suite", "env_id", "score_version")):
                raise ValueError(f"{extra}: its {REFERENCE_POLICY} run on {key[0]} seed {key[1]} is not of {csv_name}'s "
                                 "experiment (scenario, seed, suite, env or score version): regenerate it with the "
                                 "same code, scenarios and seeds")
        elif (r["policy"], *key) not in have:
            added.append(r)
    scenarios = {r["scenario"] for r in added}
    scored = add_scores([*(r for r in rows if r["policy"] == REFERENCE_POLICY and r["scenario"] in scenarios), *added])
    return rows + [r for r in scored if r["policy"] != REFERENCE_POLICY]


def _privileged(rows: Sequence[dict[str, Any]]) -> set[str]:
    from baselines import BASELINES

    return {p for p in {r["policy"] for r in rows} if p in BASELINES and BASELINES[p].privileged}


def _lines(fn: Callable[..., list[str]], csv_name: str, *args: Any) -> Callable[[], str]:
    def make() -> str:
        rows = committed_rows(csv_name)
        return "\n".join(fn(rows, *args, privileged=_privileged(rows))).rstrip() + "\n"
    return make


def _headroom(csv_name: str, group: str) -> Callable[[], str]:
    def make() -> str:
        from baselines import BASELINES

        rows = committed_rows(csv_name)
        return "\n".join(headroom_markdown(rows, group, set(BASELINES), privileged=_privileged(rows))).rstrip() + "\n"
    return make


BLOCKS: dict[str, Callable[[], str]] = {
    "tiers-test": _lines(tier_markdown, "leaderboard.csv", "test"),
    "paired-test": _lines(paired_markdown, "leaderboard.csv", "test"),
    "floors-test": _lines(floors_markdown, "leaderboard.csv", "test"),
    "reproduction": _lines(reproduction_markdown, "leaderboard.csv"),
    "tiers-validation": _lines(tier_markdown, "validation.csv", "validation"),
    "floors-validation": _lines(floors_markdown, "validation.csv", "validation"),
    "headroom-test": _headroom("leaderboard.csv", "test"),
    "headroom-validation": _headroom("validation.csv", "validation"),
    "ceiling-test": _lines(ceiling_markdown, "leaderboard.csv", "test"),
    "ceiling-validation": _lines(ceiling_markdown, "validation.csv", "validation"),
}
"""README block name -> its generator."""


def generate(name: str) -> str:
    """The text of one block."""
    return BLOCKS[name]()


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- table:{re.escape(name)} -->\n)(.*?)(<!-- /table:{re.escape(name)} -->)", re.S)


def blocks_in(text: str) -> dict[str, str]:
    """The blocks a README holds now."""
    return {n: m.group(2) for n in BLOCKS if (m := _pattern(n).search(text))}


def update_readme(path: str | Path = REPO / "README.md") -> list[str]:
    """Rewrite every block of the README; returns the names rewritten."""
    text = Path(path).read_text()
    done = []
    for name in BLOCKS:
        pat = _pattern(name)
        if pat.search(text):
            body = generate(name)
            text = pat.sub(lambda m, b=body: m.group(1) + b + m.group(3), text)
            done.append(name)
    write_atomic(path, text)
    return done


def update_pages(pages: Sequence[str | Path] = PAGES) -> dict[str, list[str]]:
    """Rewrite every block of every page; returns, per page, the names rewritten."""
    return {str(Path(p).relative_to(REPO) if Path(p).is_relative_to(REPO) else p): update_readme(p) for p in pages}


FIGURES_DIR = REPO / "docs" / "figures"


def write_figures(folder: str | Path = FIGURES_DIR) -> list[Path]:
    """The Pareto plots of the committed test-set results (``pareto_{tier}.png``, ``pareto_overall.png``):
    what the leaderboard draws into its ``plots/``, from ``docs/results/leaderboard.csv``."""
    from .leaderboard import write_pareto_plots

    rows = [r for r in committed_rows("leaderboard.csv") if r.get("group") == "test"]
    return write_pareto_plots(rows, Path(folder), _privileged(rows))


if __name__ == "__main__":  # pragma: no cover
    pages = sys.argv[1:] or PAGES
    for page, names in update_pages(pages).items():
        print(f"{page}: rewrote {', '.join(names) or 'nothing'}")
    print("drew:", ", ".join(p.name for p in write_figures()))
