"""Training curves: evaluation tracking RMSE against env steps, with the baselines' levels.

``python -m agents.plot RUN_DIR [RUN_DIR ...] --out curves.png`` reads each run's
``evaluations.csv`` and ``eval_baselines.json`` (uniform and ccl_tcl on the same
held-out evaluation episodes) and draws one line per run and the baselines as horizontal
lines. The x axis is farm control steps (0.1 s each; for ppo-ma one farm step is N agent
transitions); the left panel is logarithmic, the right one zooms on the lowest baseline.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def plot_runs(runs: list[Path], out: Path, labels: list[str] | None = None, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    levels: dict[str, float] = {}
    curves = []
    for k, run in enumerate(runs):
        with (run / "evaluations.csv").open() as f:
            rows = list(csv.DictReader(f))
        x = [int(r["env_steps"]) for r in rows]
        y = [float(r["tracking_rmse_pct"]) for r in rows]
        curves.append((x, y, labels[k] if labels else run.name))
        base = json.loads((run / "eval_baselines.json").read_text())
        for name, values in base.items():
            levels.setdefault(name, values["tracking_rmse_pct"])
    styles = {"uniform": ("tab:gray", "--"), "ccl_tcl": ("black", ":")}
    for a in (ax, zoom):
        for x, y, label in curves:
            a.plot(x, y, marker="o", ms=3, label=label)
        for name, value in levels.items():
            color, ls = styles.get(name, ("tab:red", "-."))
            a.axhline(value, color=color, ls=ls, lw=1.2, label=f"{name} ({value:.4f} %)")
        a.set_xlabel("env steps (farm control steps of 0.1 s)")
        a.grid(True, which="both", alpha=0.3)
    ax.set_yscale("log")
    ax.set_ylabel("tracking RMSE (% of farm rated), held-out eval")
    ax.set_title(title or "Evaluation during training")
    ax.legend(fontsize=8)
    best = min(levels.values()) if levels else min(min(y) for _, y, _ in curves)
    zoom.set_ylim(0.85 * best, 1.25 * best)
    zoom.set_title("zoom on the lowest baseline (linear)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m agents.plot", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (with evaluations.csv)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--labels", nargs="*", default=None, help="one label per run")
    parser.add_argument("--title", default=None)
    ns = parser.parse_args()
    print(plot_runs(ns.runs, ns.out, ns.labels, ns.title))


if __name__ == "__main__":
    main()
