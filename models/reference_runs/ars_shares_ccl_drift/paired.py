"""Paired with teq_ccl on the fresh validation episodes: per tier and overall, stratified bootstrap over
(training run, episode) pairs within tiers (5000 resamples), and over training runs only (runs x tiers)."""
import json, sys
import numpy as np
from apc_env.app import agents_report as ar
d = json.load(open(sys.argv[1]))
SC = ["val_easy", "val_ccl_saturates", "val_tcl_saturates", "val_field"]
base = {sc: np.array(d["teq_ccl"][sc]) for sc in SC}
groups = {}
for g in sys.argv[2:]:
    label, specs = g.split("=", 1)
    groups[label] = specs.split(",")
for label, specs in groups.items():
    rng = np.random.default_rng(0)  # each group's resamples alone
    diffs = {sc: np.stack([np.array(d[s][sc]) - base[sc] for s in specs]) for sc in SC}  # (runs, episodes)
    means = np.array([[np.mean(d[s][sc]) for sc in SC] for s in specs])
    runs_tiers = np.array([[diffs[sc][i].mean() for sc in SC] for i in range(len(specs))])
    p, lo, hi = ar.interval(ar.mean_difference, runs_tiers)
    # episodes: resample episodes within tier (the same episodes for every run: paired), runs within tier
    boot = []
    for _ in range(5000):
        tot = []
        for sc in SC:
            x = diffs[sc]
            r = rng.integers(0, x.shape[0], x.shape[0]); e = rng.integers(0, x.shape[1], x.shape[1])
            tot.append(x[r][:, e].mean())
        boot.append(np.mean(tot))
    elo, ehi = np.percentile(boot, [2.5, 97.5])
    per = {sc: "%+.2f" % diffs[sc].mean() for sc in SC}
    pos = np.mean([(diffs[sc] > 0).mean() for sc in SC])
    print(f"{label}: per run {means.mean(1).round(2).tolist()} mean {means.mean():.2f}; vs teq_ccl {p:+.2f} "
          f"[{lo:+.2f}, {hi:+.2f}] (runs) [{elo:+.2f}, {ehi:+.2f}] (runs and episodes); per tier {per}; "
          f"episodes above {pos:.2f}")
