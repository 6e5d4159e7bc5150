"""Diagnosis 3: the score's terms per scenario for theta and theta + step (validation and fresh training episodes)."""
import dataclasses, functools, json, sys
from pathlib import Path
import numpy as np, torch
from safetensors.torch import load_file
from agents.ars import Args, Trainer, eval_policy
from agents.config import load_config
from agents.common import seed_everything
from agents import runner
exec(open("runs/diag_steps.py").read())

_, args = load_config("configs/agents/ars_shares.yaml", Args, "ars")
tr = kept_trainer(dataclasses.replace(args, n_directions=1, top_directions=1))
theta = tr.network.flat().double().numpy()
S = steps()
build = eval_policy(args)
keys = ["score", "thrust_spread_kn", "thrust_del_kn", "pitch_travel_deg_s", "tracking_mae_pct"]
out = {}
for scen, seeds in (
                    (sys.argv[2].split(","), list(range(20000, 20008))),):
    a = dataclasses.replace(args, eval_scenarios=scen, eval_seeds=seeds)
    run = runner.Run("ars", a, "runs/diag3_eval")
    scs = run.evaluation_scenarios()
    for label in sys.argv[3:]:
        step = 0 * theta if label == "theta" else S[label]
        tr.network.set_flat(torch.as_tensor(theta + step, dtype=torch.float32))
        tr.network.set_training_mode(False)
        res = {}
        for group in runner.batch_groups(list(range(len(scs))), scs):
            fac = functools.partial(runner._blocked_policy, lambda lay, sc: build(tr.network, lay, tr.normalizer(), sc),
                                    scs[group[0]], len(seeds))
            res.update(zip(group, run.score_runs(fac, [scs[i] for i in group])))
        for i, sc in enumerate(scs):
            rows = [r.metrics for r in res[i]]
            out[f"{label}|{sc.name}"] = {k: float(np.mean([r[k] for r in rows])) for k in keys}
            out[f"{label}|{sc.name}"]["per_episode_score"] = [round(float(r["score"]), 2) for r in rows]
            print(label, sc.name, {k: round(v, 4) for k, v in out[f"{label}|{sc.name}"].items() if k != "per_episode_score"}, flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
