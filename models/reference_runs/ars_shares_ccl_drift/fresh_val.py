"""Agents and teq_ccl on fresh validation episodes (the val_* scenarios, episode seeds 20000-20015), per episode."""
import json, sys, time
import numpy as np
from apc_env.app.specs import evaluate
from apc_env.scenario import load_scenario
SC = ["val_easy", "val_ccl_saturates", "val_tcl_saturates", "val_field"]
import os
SEEDS = list(range(int(os.environ.get("FIRST_SEED", "20000")), int(os.environ.get("FIRST_SEED", "20000")) + 16))
out = json.load(open(sys.argv[1])) if len(sys.argv) > 1 and __import__("os").path.exists(sys.argv[1]) else {}
for spec in sys.argv[2:]:
    if spec in out:
        continue
    t0 = time.perf_counter()
    out[spec] = {sc: [float(r.metrics["score"]) for r in evaluate(spec, load_scenario(sc), SEEDS)] for sc in SC}
    print(spec, {sc: round(float(np.mean(v)), 2) for sc, v in out[spec].items()},
          round(float(np.mean([np.mean(v) for v in out[spec].values()])), 2), "%.0f s" % (time.perf_counter() - t0), flush=True)
    json.dump(out, open(sys.argv[1], "w"), separators=(",", ":"))  # compact: models/ is under 5 MB
