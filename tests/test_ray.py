"""The Ray backend on a Ray of 2 CPUs (two nodes on one host): the same numbers as the process pool, a sweep
that finishes and whose killed trial resumes exactly.

Needs the ``[ray]`` extra, which pins gymnasium 1.2.2, so it runs in a venv of its own
(``.ci/run`` makes one) and not under ``-n``: ``python -m pytest -q -m ray tests/test_ray.py``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray")

from apc_env.app.cli import main  # noqa: E402
from apc_env.app.leaderboard import run_leaderboard  # noqa: E402
from apc_env.app.ray_backend import chunks, cluster  # noqa: E402
from apc_env.scenario import load_scenario  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def local_ray():
    """A Ray of 2 CPUs on this host for the module: a head node and a second node of 1 CPU each
    (``ray.cluster_utils.Cluster``), joined by its address as ``--ray HOST:PORT`` joins one; the
    backend then uses the connected Ray as it is."""
    from ray.cluster_utils import Cluster

    nodes = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    nodes.add_node(num_cpus=1)
    try:
        with cluster(nodes.address, 2):
            assert sum(n["Alive"] for n in ray.nodes()) == 2
            yield
    finally:
        nodes.shutdown()


def _short(folder: Path, seconds: float) -> str:
    """paper_13 cut to ``seconds``, as a scenario file named short_13 (a YAML path: resolved by the driver)."""
    data = load_scenario("paper_13", episode_s=seconds, eval_start_s=seconds / 4, signal_start_s=seconds / 4).to_dict()
    data["name"] = "short_13"
    path = folder / "short_13.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory) -> str:
    return _short(tmp_path_factory.mktemp("scenarios"), 40.0)


def test_chunks():
    assert chunks([0, 1, 2], None) == [(0, 1, 2)]
    assert chunks([0, 1, 2], 2) == [(0, 1), (2,)]


def test_leaderboard_on_ray_equals_the_process_pool(local_ray, tiny_yaml, tmp_path):
    args = ([tiny_yaml], [0, 1], ["uniform", "ccl"])
    pooled = run_leaderboard(*args, tmp_path / "pool", workers=2, progress=False)
    on_ray = run_leaderboard(*args, tmp_path / "ray", workers=2, progress=False, ray="local")
    chunked = run_leaderboard(*args, tmp_path / "ray1", workers=2, progress=False, ray="local", seeds_per_task=1)
    assert on_ray == pooled and chunked == pooled
    assert (tmp_path / "ray" / "results.csv").read_text() == (tmp_path / "pool" / "results.csv").read_text()
    manifest = json.loads((tmp_path / "ray" / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["backend"] == "ray"


def test_leaderboard_resume_on_ray(local_ray, tiny_yaml, tmp_path):
    """A pair's JSONs removed (as after a Ctrl-C): --resume on Ray runs only it, and the tables are the same."""
    out = tmp_path / "lb"
    argv = ["leaderboard", "--policies", "uniform", "--scenarios", tiny_yaml, "--seeds", "0", "--out", str(out),
            "--no-progress", "--ray"]
    assert main(argv) == 0
    table = (out / "results.csv").read_text()
    (out / "runs" / "short_13" / "uniform_seed0.json").unlink()
    assert main(argv + ["--resume"]) == 0
    assert (out / "results.csv").read_text() == table


def test_evaluate_on_ray_equals_in_process(local_ray, tiny_yaml, tmp_path):
    base = ["evaluate", "--policy", "ccl", "--scenario", tiny_yaml, "--seeds", "0", "1"]
    assert main(base + ["--out", str(tmp_path / "local.json")]) == 0
    assert main(base + ["--out", str(tmp_path / "ray.json"), "--ray", "--seeds-per-task", "1"]) == 0
    assert json.loads((tmp_path / "ray.json").read_text()) == json.loads((tmp_path / "local.json").read_text())


def test_bad_ray_input_is_one_line(capsys, tiny_yaml, tmp_path):
    assert main(["evaluate", "--policy", "ccl", "--scenario", tiny_yaml, "--ray", "not an address"]) == 2
    assert "is not a cluster address" in capsys.readouterr().err
    assert main(["leaderboard", "--policies", "ccl", "--out", str(tmp_path), "--ray", "--seeds-per-task", "0"]) == 2
    assert "--seeds-per-task: must be >= 1" in capsys.readouterr().err


def _kill_after_first_checkpoint(run: Path) -> None:
    """Leave a finished run folder as a SIGKILL after its first checkpoint leaves it: no final model, no
    timing, only the first checkpoint (the evaluations after it are dropped on resume)."""
    shutil.rmtree(run / "model")
    (run / "timing.json").unlink()
    checkpoints = sorted((run / "checkpoints").glob("step_*"))
    assert len(checkpoints) >= 2
    for later in checkpoints[1:]:
        shutil.rmtree(later)


def test_sweep_finishes_and_a_killed_trial_resumes(local_ray, tmp_path):
    from _tiny import tiny_config

    tiny_yaml = _short(tmp_path, 20.0)
    config = tiny_config("ppo", tmp_path, eval_seeds=[10000], eval_every=1024)  # checkpoints at 512 and 1024
    out = tmp_path / "sweep"
    argv = ["sweep", "--algo", "ppo", "--config", str(config), "--seeds", "0", "1", "--out", str(out), "--ray",
            "--report-scenarios", tiny_yaml, "--report-seeds", "0"]
    assert main(argv) == 0
    runs = [out / "ppo" / "seed0", out / "ppo" / "seed1"]
    assert all((r / "model" / "model.json").is_file() for r in runs)
    table = (out / "report" / "test_results.md").read_text()
    assert "| ppo | 2 x 1 |" in table

    # the agents' rows of the Ray leaderboard equal a process-pool leaderboard of the same (shipped) model
    pooled = run_leaderboard([tiny_yaml], [0], [f"ppo_seed0={runs[0]}"], tmp_path / "pool", workers=1,
                             progress=False)
    ray_row = json.loads((out / "report" / "agents" / "runs" / "short_13" / "ppo_seed0_seed0.json").read_text())
    assert ray_row == next(r for r in pooled if r["policy"] == "ppo_seed0")

    assert main(argv) == 2  # the folder holds a sweep: --resume or another folder
    finished = (runs[1] / "model" / "policy.safetensors").read_bytes()
    _kill_after_first_checkpoint(runs[1])
    assert main(argv[:-4] + ["--resume", "--no-report"]) == 0
    assert (runs[1] / "model" / "policy.safetensors").read_bytes() == finished  # exact resume
    assert (runs[1] / "timing.json").is_file()


# ---------------------------------------------------------------------------- RLlib multi-agent PPO

def _rllib_config(tmp_path: Path, policies: str) -> Path:
    """A tiny rllib-ppo-ma config: 2 iterations of 2 farms x 32 steps (576 agent steps each), evaluations only
    at the start and the end."""
    from _tiny import tiny_config

    return tiny_config("rllib-ppo-ma", tmp_path, name=f"rllib_{policies}", policies=policies, eval_seeds=[10000])


@pytest.mark.parametrize("policies", ["shared", "per_turbine"])
def test_rllib_ppo_ma_trains_and_its_export_is_evaluated(local_ray, tiny_yaml, policies, tmp_path):
    run = tmp_path / "run"
    argv = ["train", "--algo", "rllib-ppo-ma", "--config", str(_rllib_config(tmp_path, policies)), "--out", str(run)]
    assert main(argv) == 0
    assert [r["timesteps"] for r in json.loads((run / "iterations.json").read_text())] == [576, 1152]
    assert sorted(p.name for p in (run / "model").iterdir()) == [
        "config.yaml", "model.json", "policy.safetensors", "vecnormalize.npz"]
    assert [row.split(",")[0] for row in (run / "evaluations.csv").read_text().splitlines()[1:]] == ["0", "1152"]

    out = tmp_path / "evaluation.json"
    assert main(["evaluate", "--policy", str(run), "--scenario", tiny_yaml, "--seeds", "0", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["policy"] == "run" and result["scenario"] == "short_13" and result["score"] > 0

    # the Ray leaderboard ranks it beside a baseline, its row the same as evaluate's
    rows = run_leaderboard([tiny_yaml], [0], ["ccl", f"rllib={run}"], tmp_path / "lb", workers=2, progress=False,
                           ray="local")
    row = next(r for r in rows if r["policy"] == "rllib")
    assert {k: v for k, v in row.items() if k != "policy"} == {k: v for k, v in result.items() if k != "policy"}
    assert main(argv + ["--resume"]) == 2  # not resumable: a one-line refusal before any work


@pytest.mark.parametrize("policies", ["shared", "per_turbine"])
def test_exported_actions_equal_rllibs_deterministic_actions(local_ray, policies, tmp_path):
    """The exported network (tensors mapped by name onto plain torch) against RLlib's own modules, on the
    normalised observations of an episode of the training env: the same deterministic actions, bitwise."""
    import numpy as np
    import torch

    from agents import rllib_ppo_ma
    from agents.train import resolve_args

    args = resolve_args("rllib-ppo-ma", _rllib_config(tmp_path, policies))
    algo = rllib_ppo_ma.build_algo(args)
    try:
        algo.train()
        exported = rllib_ppo_ma.export(algo, args, rllib_ppo_ma.observation_space(args))
        env = rllib_ppo_ma._featured_env(args, args.scenarios()[0])
        obs, _ = env.reset(seed=3)
        rng, rows = np.random.default_rng(0), []
        for _ in range(40):
            rows.append(np.stack([obs[a] for a in env.possible_agents]))
            obs, *_ = env.step({a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.possible_agents})
        x = exported.normalizer(np.concatenate(rows))  # (40 * 9, d): farm by farm, turbine by turbine
        ours, _ = exported.network.predict(x)
        theirs = np.empty((40, 9), np.float32)
        per_turbine = torch.as_tensor(x).reshape(40, 9, -1)
        for i, agent in enumerate(env.possible_agents):
            module = algo.get_module("shared" if policies == "shared" else agent)
            with torch.no_grad():
                inputs = module.forward_inference({"obs": per_turbine[:, i]})["action_dist_inputs"]
                mean = module.get_inference_action_dist_cls().from_logits(inputs).to_deterministic().sample()
            theirs[:, i] = np.clip(mean.numpy()[:, 0], -1.0, 1.0)
    finally:
        algo.stop()
    np.testing.assert_array_equal(ours.reshape(40, 9), theirs)
    assert np.std(theirs) > 0
