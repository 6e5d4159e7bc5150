"""Diagnosis 2: do the iteration's steps improve *fresh* episodes of the training scenarios (16 each)?"""
import dataclasses, json
from pathlib import Path
import numpy as np, torch
from safetensors.torch import load_file
from agents.ars import Args, Trainer
from agents.config import load_config
from agents.common import seed_everything
exec(open("runs/diag_steps.py").read())  # defines steps(): label -> step vector, from runs/diag_returns.npz

_, args = load_config("configs/agents/ars_shares.yaml", Args, "ars")
import sys
scen = sys.argv[1].split(",")
args = dataclasses.replace(args, n_directions=4, top_directions=4, num_envs=16 * len(scen), scenario=scen, reward_transform='teq_spread')
SPREAD = []
def _shaped(self, reward, info):
    SPREAD.append(np.asarray(info['reward_thrust_spread'], float))
    return np.asarray(reward, float)
Trainer._shaped = _shaped
tr = kept_trainer(args)
labels, thetas = stepped_thetas(tr.network.flat().double().numpy())
res = {}
for part, name, seeds in fresh_parts(args):
    SPREAD.clear()
    r = tr._episodes(part, thetas, seeds)              # (8, 16)
    sp = np.sum(SPREAD, axis=0).reshape(8, 16); ds = sp[1:] - sp[0]
    d = r[1:] - r[0]                                   # paired with theta on the same episodes
    res[name] = {lab: [float(d[i].mean()), float(d[i].std(ddof=1) / np.sqrt(16)), int((d[i] > 0).sum()), float(ds[i].mean()), float((d[i] - ds[i]).mean())]
                 for i, lab in enumerate(labels[1:])}
    print(name, json.dumps({k: [round(x, 1) for x in v] for k, v in res[name].items()}), flush=True)
json.dump(res, open("runs/diag5.json", "w"), indent=1)
