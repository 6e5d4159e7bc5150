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
