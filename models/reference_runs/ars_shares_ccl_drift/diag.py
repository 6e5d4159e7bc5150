"""Diagnosis: per-training-scenario ARS update directions at the shipped seed-1 kept model (issue 27)."""
import json, sys, time
from pathlib import Path
import numpy as np, torch
from safetensors.torch import load_file
from agents.ars import Args, Trainer, iteration_draws, eval_policy
from agents.config import load_config
from agents import runner
from agents.common import seed_everything
exec(open("runs/diag_steps.py").read())  # kept_trainer()

_, args = load_config("configs/agents/ars_shares.yaml", Args, "ars")
tr = kept_trainer(args)
theta = tr.network.flat().double()
# replay the generator: the kept model is after 8 iterations; iteration 9's draws come next
for _ in range(8):
    iteration_draws(tr.rng, args.n_directions, theta.numel(), tr.per, len(tr.venvs))
directions, seeds = iteration_draws(tr.rng, args.n_directions, theta.numel(), tr.per, len(tr.venvs))
both = torch.cat([theta + args.noise_std * directions, theta - args.noise_std * directions]).float()
t0 = time.perf_counter()
R = [tr._episodes(p, both, s) for p, s in enumerate(seeds)]
print("episodes s", time.perf_counter() - t0, flush=True)
np.savez("runs/diag_returns.npz", *R, directions=directions.numpy(), theta=theta.numpy())
N, b, a = args.n_directions, args.top_directions, args.step_size
D = directions.numpy()
Z = [(r - r.mean(0)) / (r.std(0) + 1e-12) for r in R]
names = args.scenarios()

def update(score, top=None, sigma=None):
    plus, minus = score[:N], score[N:]
    if top is None:
        top = np.argsort(-np.maximum(plus, minus), kind="stable")[:b]
    if sigma is None:
        sigma = np.concatenate([plus[top], minus[top]]).std() + 1e-12
    return a / (b * sigma) * ((plus[top] - minus[top])[:, None] * D[top]).sum(0), top, sigma

full, top, sigma = update(np.concatenate(Z, 1).mean(1))
cos = lambda u, v: float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-30))
out = {"top_full": top.tolist(), "sigma_full": sigma, "full_norm": float(np.linalg.norm(full))}
comp, alone, grad = {}, {}, {}
for n, z_ in zip(names, Z):
    s = z_.mean(1)
    comp[n] = update(s, top, sigma)[0] / len(names)          # its share of the actual update
    alone[n], t_, _ = update(s)                              # the update it alone would make
    grad[n] = ((s[:N] - s[N:])[:, None] * D).sum(0)          # all-16-direction gradient estimate
    out[f"top_alone:{n}"] = t_.tolist()
    out[f"diffs:{n}"] = (s[:N] - s[N:]).round(3).tolist()
print("sum of components == full:", np.allclose(sum(comp.values()), full))
for kind, d in (("component", comp), ("alone", alone), ("gradient16", grad)):
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            out[f"cos_{kind}:{x}|{y}"] = cos(d[x], d[y])
        out[f"cos_{kind}_vs_full:{x}"] = cos(d[x], full)
        out[f"norm_{kind}:{x}"] = float(np.linalg.norm(d[x]))
# raw returns per scenario: spread of the direction differences relative to the per-episode std
for n, r in zip(names, R):
    out[f"raw_mean:{n}"] = float(r.mean()); out[f"raw_std_over_policies:{n}"] = r.std(0).round(2).tolist()
print(json.dumps(out, indent=1), flush=True)
json.dump(out, open("runs/diag.json", "w"), indent=1)

if "--eval" in sys.argv:
    run = runner.Run("ars", args, "runs/diag_eval")
    Path("runs/diag_eval").mkdir(exist_ok=True)
    build = eval_policy(args)
    tr.network.set_training_mode(False)
    tr.stats.merge()  # as the run does after the iteration, before its evaluation
    cands = [("full", full)] + [(f"alone:{n}", alone[n]) for n in names]
    for i, (label, step) in enumerate(cands):
        tr.network.set_flat(torch.as_tensor(theta.numpy() + step, dtype=torch.float32))
        row = run.evaluate_at(i, lambda layout, sc: build(tr.network, layout, tr.normalizer(), sc))
        print(label, {k: round(v, 2) for k, v in row.items() if k.startswith("score")}, flush=True)
