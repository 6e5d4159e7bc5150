def steps():
    import numpy as np
    f = np.load("runs/diag_returns.npz")
    R = [f["arr_0"], f["arr_1"], f["arr_2"]]
    D = f["directions"]; N, b, a = 16, 8, 0.01
    Z = [(r - r.mean(0)) / (r.std(0) + 1e-12) for r in R]
    def update(score, top=None, sigma=None, k=b):
        plus, minus = score[:N], score[N:]
        if top is None:
            top = np.argsort(-np.maximum(plus, minus), kind="stable")[:k]
        if sigma is None:
            sigma = np.concatenate([plus[top], minus[top]]).std() + 1e-12
        return a / (k * sigma) * ((plus[top] - minus[top])[:, None] * D[top]).sum(0)
    allz = np.concatenate(Z, 1).mean(1)
    names = ["train_3x3_short", "train_waked", "train_field"]
    out = {"full": update(allz)}
    out.update({f"alone:{n}": update(z.mean(1)) for n, z in zip(names, Z)})
    out["top4"] = update(allz, k=4)
    out["top16"] = update(allz, k=16)
    out["laminar_only"] = update(np.concatenate(Z[:2], 1).mean(1))
    return out


def kept_trainer(args):
    """A ``Trainer`` of ``args`` (seeded as the run) holding the shipped seed-1 kept network and its statistics."""
    from pathlib import Path
    import numpy as np
    from safetensors.torch import load_file
    from agents.ars import Trainer
    from agents.common import seed_everything
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)
    tr = Trainer(args)
    m = Path("models/ars_shares_ccl/seed1/model")
    tr.network.load_state_dict(load_file(str(m / "policy.safetensors")))
    z = np.load(m / "vecnormalize.npz")
    tr.stats.mean, tr.stats.var, tr.stats.count = z["obs_mean"].copy(), z["obs_var"].copy(), float(z["obs_count"])
    return tr


def stepped_thetas(theta):
    """``(labels, thetas)``: theta, then theta plus each step of :func:`steps`, as (8, P) float32 parameters."""
    import numpy as np
    import torch
    S = steps()
    labels = ["theta"] + list(S)
    assert len(labels) == 8, labels
    return labels, torch.as_tensor(np.stack([theta] + [theta + S[k] for k in S]), dtype=torch.float32)


def fresh_parts(args):
    """``(part, scenario name, 16 episode seeds)`` of each training scenario, the seeds fresh (generator 424242)."""
    import numpy as np
    rng = np.random.default_rng(424242)
    for part, name in enumerate(args.scenarios()):
        yield part, name, rng.integers(0, 10000, 16)
