"""Resuming training: exact (bitwise) for every algorithm, and every wrong resume is one line before work.

A run resumed from the checkpoint it wrote halfway must end with the same network,
optimizer state, env state and evaluations as the same run never stopped (the checkpoint
of a Ctrl-C is written by the same code at the next rollout boundary; that path is
``tests/test_agents.py::test_ppo_interrupt_then_resume``). Runs are tiny (``tests/_tiny.py``).
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

from _tiny import tiny_config  # noqa: E402
from agents.algos import ALGORITHMS  # noqa: E402
from agents.train import resolve_args, train  # noqa: E402
from apc_env.app.cli import UsageError, main  # noqa: E402

TEN_S = {"episode_s": 10.0, "signal_start_s": 2.0, "eval_start_s": 2.0}
QUICK = {"eval_every": 10**6, "checkpoint_every": 10**6, "eval_seeds": [10000],
         "scenario_overrides": TEN_S, "eval_overrides": TEN_S}
"""Evaluations and checkpoints only at the ends; 100-step episodes, so that several end (and
restart) within a run, before and after the interruption."""
CASES = {  # total timesteps, the checkpoint to resume from
    "ppo": (384, 256),  # rollouts of 128 (2 farms x 64): the checkpoint is mid-episode
    "sac": (300, 180),  # learning from step 100; SAC's boundary is every env step of 2 farms
    "ppo-ma": (1728, 1152),  # rollouts of 576 agent steps (1 farm x 9 agents x 64)
    "rppo": (384, 256),  # as ppo; the checkpoint holds the LSTM states of the rollout boundary
    "ars": (2400, 1600),  # iterations of 2 x 2 directions x 2 farms x 100 steps; the checkpoint after the second
}


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(False)


def _evaluations(run: Path) -> list[dict[str, str]]:
    with (run / "evaluations.csv").open() as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def _final_checkpoint(run: Path) -> Path:
    return sorted((run / "checkpoints").glob("step_*"))[-1]


def _same_tensors(a: Path, b: Path) -> None:
    ta, tb = load_file(a), load_file(b)
    assert ta.keys() == tb.keys()
    for key in ta:
        assert torch.equal(ta[key], tb[key]), key


RESUMABLE = [name for name, row in ALGORITHMS.items() if row.extra == "train"]
"""The SB3 trainers (rllib-ppo-ma, of the [ray] extra, is not resumable: its checkpoints would be pickled)."""


def test_every_resumable_algorithm_has_a_case():
    assert sorted(CASES) == sorted(RESUMABLE)


@pytest.mark.parametrize("algo", RESUMABLE)
def test_resume_equals_an_uninterrupted_run_bitwise(algo, tmp_path):
    total, half = CASES[algo]
    config = tiny_config(algo, tmp_path, total_timesteps=total, **{**QUICK, "checkpoint_every": half}, keep_checkpoints=2)
    straight = train(algo, config, tmp_path / "straight", progress=False)
    assert sorted(p.name for p in (straight.parent / "checkpoints").iterdir()) == [f"step_{half:09d}", f"step_{total:09d}"]

    out = tmp_path / "resumed"  # the same run as it was when it wrote the checkpoint at `half`
    shutil.copytree(straight.parent, out)
    shutil.rmtree(out / "model")
    shutil.rmtree(out / "checkpoints" / f"step_{total:09d}")
    resumed = train(algo, config, out, resume=True, progress=False)

    _same_tensors(straight / "policy.safetensors", resumed / "policy.safetensors")
    a, b = _final_checkpoint(straight.parent), _final_checkpoint(out)
    assert a.name == b.name == f"step_{total:09d}"
    _same_tensors(a / "optimizers.safetensors", b / "optimizers.safetensors")  # optimizers, variables, torch RNG
    with np.load(a / "arrays.npz", allow_pickle=False) as xa, np.load(b / "arrays.npz", allow_pickle=False) as xb:
        assert xa.files == xb.files  # envs mid-episode, wrappers, SB3's last observations, numpy RNG
        for key in xa.files:
            np.testing.assert_array_equal(xa[key], xb[key], err_msg=key)
    assert _evaluations(straight.parent) == _evaluations(out)
    assert json.loads((b / "state.json").read_text())["resumed_from"] == f"step_{half:09d}"


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    """A finished tiny PPO run of 256 steps (checkpoint at 256)."""
    tmp = tmp_path_factory.mktemp("resume_errors")
    config = tiny_config("ppo", tmp, total_timesteps=256, **QUICK)
    torch.set_num_threads(1)
    model = train("ppo", config, tmp / "run", progress=False)
    return config, model.parent


def _cli(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_wrong_resumes_are_one_line_before_any_work(ppo_run, tmp_path, capsys):
    config, run = ppo_run
    saved = (run / "config.yaml").read_text()
    cases = [
        (["--out", run], f"apc-bench train: error: {run} already holds a run: add --resume to continue it, "
                         "or give another --out"),
        (["--out", run, "--resume", "--seed", 2], f"apc-bench train: error: --resume: seed is 1 in {run / 'config.yaml'} "
                                                  "but 2 now; only total_timesteps (--total-steps) may change when resuming"),
        (["--out", run, "--resume", "--total-steps", 128], f"apc-bench train: error: --total-steps 128 is below the 256 "
                                                           f"steps {run} has already trained: give at least 256"),
        (["--out", tmp_path / "empty", "--resume"], f"apc-bench train: error: --resume: {tmp_path / 'empty'} holds no "
                                                    "run to resume (no config.yaml): drop --resume to start one there"),
    ]
    for extra, message in cases:
        code, out, err = _cli(["train", "--algo", "ppo", "--config", config, *extra], capsys)
        assert (code, err.strip()) == (2, message)
        assert "Traceback" not in err and out == ""
    sac = tiny_config("sac", tmp_path)
    code, _, err = _cli(["train", "--algo", "sac", "--config", sac, "--out", run, "--resume"], capsys)
    assert (code, err.strip()) == (2, f"apc-bench train: error: --resume: {run} is a ppo run, not sac: "
                                      "resume it with --algo ppo")
    assert (run / "config.yaml").read_text() == saved  # no false total written
    with pytest.raises(UsageError, match="already holds a run") as raised:  # --debug: the traceback
        main(["train", "--algo", "ppo", "--config", str(config), "--out", str(run), "--debug"])
    assert isinstance(raised.value.__cause__, ValueError)


def test_resume_without_a_checkpoint_says_it_starts_from_zero(ppo_run, tmp_path, capsys):
    from agents.config import save_config
    from agents.runner import Run

    config, _ = ppo_run
    args = resolve_args("ppo", config)
    (tmp_path / "run").mkdir()
    save_config(tmp_path / "run" / "config.yaml", "ppo", args)  # a run killed before its first checkpoint
    assert Run("ppo", args, tmp_path / "run").prepare(resume=True) is None
    assert "has no checkpoint yet: training it from step 0" in capsys.readouterr().out


def test_resume_of_a_finished_run_trains_nothing(ppo_run, tmp_path, capsys):
    config, run = ppo_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    before = load_file(copy / "model" / "policy.safetensors")
    train("ppo", config, copy, resume=True, progress=False)
    assert "already trained to step 256" in capsys.readouterr().out
    after = load_file(copy / "model" / "policy.safetensors")
    assert all(torch.equal(before[k], after[k]) for k in before)
