"""``leaderboard --resume`` continues only the leaderboard it was started as: same policies (an agent by
its model folder and the digest of its files), the same scenarios (by hash), seeds and versions.

The manifest is written at the start, before any pair runs, so a leaderboard stopped at once is the
state these tests build (``manifest.json`` alone): they check, without simulating, that each change
is refused in one line naming it. ``test_leaderboard.py`` resumes a real, partly finished run.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

import apc_env.app.leaderboard as lb
from apc_env.app.cli import main
from apc_env.scenario import load_scenario

MODELS = Path(__file__).resolve().parent.parent / "models" / "ars_residual_teq_ccl_ff"


@pytest.fixture
def setup(tmp_path):
    """A scenario file, two run folders of one shipped agent (``seed1``, and ``seed1001`` of the same
    configuration), and a leaderboard folder started with the first."""
    if not (MODELS / "seed1" / "model").is_dir():
        pytest.skip("no shipped models")
    data = load_scenario("paper_13", episode_s=40, eval_start_s=10, signal_start_s=10).to_dict()
    data["name"] = "short_13"
    scenario = tmp_path / "short_13.yaml"
    scenario.write_text(yaml.safe_dump(data))
    runs = tmp_path / "runs"
    for seed in ("seed1", "seed1001"):
        shutil.copytree(MODELS / seed, runs / seed)
    out = tmp_path / "lb"
    policies = ["uniform", f"ars={runs / 'seed1'}"]
    _start(out, [str(scenario)], [0, 1], policies)
    return {"scenario": scenario, "data": data, "runs": runs, "out": out, "policies": policies}


def _start(out: Path, scenarios, seeds, policies) -> None:
    """What run_leaderboard writes before its first pair: the manifest, ``"status": "running"``."""
    plan = lb.check_leaderboard(scenarios, seeds, policies, out, workers=1)
    out.mkdir(parents=True, exist_ok=True)
    lb._write_json(out / "manifest.json", {"status": "running", **plan, "policy_specs": policies})


def _refused(setup, match, *, scenarios=None, seeds=(0, 1), policies=None) -> str:
    with pytest.raises(ValueError, match=match) as err:
        lb.check_leaderboard(scenarios or [str(setup["scenario"])], list(seeds), policies or setup["policies"],
                             setup["out"], workers=1, resume=True)
    message = str(err.value)
    assert "\n" not in message and len(message) < 400, message
    return message


def test_the_same_inputs_resume(setup):
    plan = lb.check_leaderboard([str(setup["scenario"])], [0, 1], setup["policies"], setup["out"], workers=1,
                                resume=True)
    saved = json.loads((setup["out"] / "manifest.json").read_text())
    assert {k: saved[k] for k in lb.PLAN_KEYS} == plan
    ident = plan["policy_identities"]["ars"]
    assert ident["path"] == str((setup["runs"] / "seed1" / "model").resolve()) and len(ident["model_sha256"]) == 64
    assert plan["policy_identities"]["uniform"] == {"baseline": "uniform"}
    assert len(plan["scenario_hashes"]["short_13"]) == 16


def test_another_run_folder_under_the_same_name_is_refused(setup):
    other = setup["runs"] / "seed1001"
    message = _refused(setup, "was started with policy 'ars'", policies=["uniform", f"ars={other}"])
    assert str(setup["runs"] / "seed1") in message and str(other) in message


def test_a_changed_model_file_is_refused(setup):
    model = setup["runs"] / "seed1" / "model"
    shutil.copy(setup["runs"] / "seed1001" / "model" / "policy.safetensors", model / "policy.safetensors")
    _refused(setup, r"policy 'ars' of model files sha256 [0-9a-f]{12}\.\.\., but .* now holds [0-9a-f]{12}\.\.\. "
                    r"\(its files changed\)")


def test_an_edited_scenario_file_is_refused(setup):
    data = dict(setup["data"], wind={**setup["data"]["wind"], "wind_speed_m_s": 15.0})
    setup["scenario"].write_text(yaml.safe_dump(data))
    _refused(setup, r"scenario 'short_13' of hash [0-9a-f]{16}, but it now has hash [0-9a-f]{16} \(its file or an "
                    r"override changed\)")


def test_other_seeds_are_refused(setup):
    _refused(setup, r"was started with seeds \[0, 1\], not \[0, 1, 2\]", seeds=(0, 1, 2))


def test_another_version_is_refused(setup, monkeypatch):
    monkeypatch.setattr(lb, "__version__", "99.0")
    _refused(setup, r"was started with version [0-9.]+, not 99.0:")
    monkeypatch.undo()
    monkeypatch.setattr(lb, "SCORE_VERSION", "score-v99")
    _refused(setup, r"was started with score_version score-v1, not score-v99:")


def test_a_manifest_of_an_older_apc_bench_is_refused(setup):
    path = setup["out"] / "manifest.json"
    saved = json.loads(path.read_text())
    del saved["scenario_hashes"]
    path.write_text(json.dumps(saved))
    _refused(setup, r"its manifest.json has no scenario_hashes \(written by an older apc-bench\)")


def test_the_cli_says_it_in_one_line_before_any_work(setup, capsys):
    other = setup["runs"] / "seed1001"
    argv = ["leaderboard", "--scenarios", str(setup["scenario"]), "--seeds", "0", "1", "--policies", "uniform",
            "--agents", f"ars={other}", "--workers", "1", "--out", str(setup["out"]), "--resume"]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == (f"apc-bench leaderboard: error: --resume: {setup['out']} was started with policy 'ars' = "
                   f"{(setup['runs'] / 'seed1' / 'model').resolve()}, not {(other / 'model').resolve()}: give the same "
                   "policies, scenarios and seeds (and apc-bench), or another --out\n")
    assert sorted(p.name for p in setup["out"].iterdir()) == ["manifest.json"]  # nothing ran, nothing was written
