"""The ``apc-bench`` command line: help, evaluate's JSON, clear errors, delegation to train and bench."""

from __future__ import annotations

import json
import shutil
import sys
import types
import zipfile
from pathlib import Path

import pytest

from apc_env.app.cli import build_parser, main
from apc_env.evaluation import ENV_ID, META_KEYS
from apc_env.scenario import SUITE_ID
from apc_env.metrics import METRIC_KEYS

COMMANDS = ("evaluate", "leaderboard", "reproduce", "train", "bench")
SHORT = ["--set", "episode_s=30", "--set", "eval_start_s=10", "--set", "signal_start_s=10"]


def run(argv, capsys):
    """(exit code, stdout, stderr) of ``apc-bench argv``; SystemExit turned into its code."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_top_level_help_lists_every_command_with_examples(capsys):
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    for cmd in COMMANDS:
        assert cmd in out
    assert "examples:" in out and "apc-bench evaluate --policy ccl" in out


@pytest.mark.parametrize("cmd", COMMANDS)
def test_subcommand_help(cmd, capsys):
    code, out, _ = run([cmd, "--help"], capsys)
    assert code == 0
    assert f"usage: apc-bench {cmd}" in out and "example:" in out


def test_no_command_prints_help(capsys):
    code, out, _ = run([], capsys)
    assert code == 2 and "commands" in out


def test_evaluate_writes_one_json_object(tmp_path, capsys):
    path = tmp_path / "out" / "ccl.json"
    code, out, _ = run(["evaluate", "--policy", "ccl", "--scenario", "paper_13", *SHORT, "--out", str(path)], capsys)
    assert code == 0
    data = json.loads(path.read_text())
    assert isinstance(data, dict)
    assert set(data) == {"policy", "scenario", "seed", *META_KEYS, "score", *METRIC_KEYS}
    assert data["policy"] == "ccl" and data["scenario"] == "paper_13" and data["seed"] == 0
    assert data["env_id"] == ENV_ID and data["score_version"] == "score-v1" and data["suite"] == SUITE_ID
    assert "tracking RMSE (kW)" in out and "ccl on paper_13" in out and "score" in out


def test_evaluate_several_seeds_writes_a_list(tmp_path, capsys):
    path = tmp_path / "runs.json"
    argv = ["evaluate", "--policy", "uniform", "--scenario", "paper_13", *SHORT, "--seeds", "3", "4", "--out", str(path)]
    code, _, _ = run(argv, capsys)
    assert code == 0
    data = json.loads(path.read_text())
    assert isinstance(data, list) and [d["seed"] for d in data] == [3, 4]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "--policy", "pid", "--scenario", "paper_13"], "unknown policy 'pid'"),
        (["evaluate", "--policy", "ccl", "--scenario", "paper_99"], "unknown scenario 'paper_99'"),
        (["evaluate", "--policy", "ccl", "--scenario", "nowhere.yaml"], "nowhere.yaml"),
        (["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--set", "speed=3"], "unknown scenario field 'speed'"),
        (["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--set", "episode_s"], "KEY=VALUE"),
        (["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--seeds", "1", "1"], "distinct"),
        (["evaluate", "--scenario", "paper_13"], "--policy"),
        (["leaderboard", "--scenarios", "paper_99", "--out", "x"], "unknown scenario 'paper_99'"),
        (["leaderboard", "--policies", "pid", "--out", "x"], "unknown policy 'pid'"),
        (["leaderboard", "--agents", "missing.zip", "--out", "x"], "missing.zip"),
        (["leaderboard", "--workers", "0", "--out", "x"], "--workers"),
        (["train", "--algo", "dqn", "--config", "c.yaml", "--out", "x"], "invalid choice: 'dqn'"),
        (["train", "--algo", "ppo", "--config", "no_such.yaml", "--out", "x"], "--config: config: no such file 'no_such.yaml'"),
    ],
)
def test_bad_arguments_give_a_message_not_a_traceback(argv, message, capsys):
    code, _, err = run(argv, capsys)
    assert code == 2
    assert message in err
    assert "Traceback" not in err


@pytest.fixture
def config_file(tmp_path):
    path = tmp_path / "ppo.yaml"
    path.write_text("algo: ppo\n")
    return path


def test_train_delegates_to_agents(monkeypatch, config_file, tmp_path, capsys):
    seen = {}
    fake = types.ModuleType("agents.train")
    fake.cli_train = lambda args: seen.setdefault("args", args) and 0
    monkeypatch.setitem(sys.modules, "agents.train", fake)
    argv = ["train", "--algo", "ppo-ma", "--config", str(config_file), "--out", str(tmp_path / "run"),
            "--total-steps", "5000", "--seed", "7", "--resume"]
    code, _, _ = run(argv, capsys)
    assert code == 0
    args = seen["args"]
    assert (args.algo, args.total_steps, args.seed, args.resume) == ("ppo-ma", 5000, 7, True)
    assert args.config == config_file and args.out == tmp_path / "run"


def test_train_defaults(monkeypatch, config_file, tmp_path, capsys):
    seen = {}
    fake = types.ModuleType("agents.train")
    fake.cli_train = lambda args: seen.setdefault("args", args) and None
    monkeypatch.setitem(sys.modules, "agents.train", fake)
    code, _, _ = run(["train", "--algo", "sac", "--config", str(config_file), "--out", str(tmp_path)], capsys)
    assert code == 0
    assert (seen["args"].total_steps, seen["args"].seed, seen["args"].resume) == (None, None, False)
    assert sorted(vars(seen["args"])) == ["algo", "config", "out", "resume", "seed", "total_steps"]


def test_train_config_defaults_to_the_shipped_one(monkeypatch, tmp_path, capsys):
    seen = {}
    fake = types.ModuleType("agents.train")
    fake.cli_train = lambda args: seen.setdefault("args", args) and None
    monkeypatch.setitem(sys.modules, "agents.train", fake)
    code, _, _ = run(["train", "--algo", "ppo", "--out", str(tmp_path)], capsys)
    assert code == 0
    assert seen["args"].config.name == "ppo.yaml" and seen["args"].config.is_file()


def test_train_bad_config_is_a_usage_error(monkeypatch, config_file, tmp_path, capsys):
    fake = types.ModuleType("agents.train")

    def check_run(algo, config, out, total_steps, seed, resume):
        raise ValueError(f"config '{config}': unknown key 'lr'")

    fake.check_run = check_run
    fake.cli_train = lambda args: pytest.fail("must not train with a bad config")
    monkeypatch.setitem(sys.modules, "agents.train", fake)
    code, _, err = run(["train", "--algo", "ppo", "--config", str(config_file), "--out", str(tmp_path)], capsys)
    assert code == 2 and "unknown key 'lr'" in err


def test_train_without_the_training_code_says_so(monkeypatch, config_file, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "agents.train", None)  # makes the import fail
    code, _, err = run(["train", "--algo", "ppo", "--config", str(config_file), "--out", str(tmp_path)], capsys)
    assert code == 1
    assert "cannot import the training code" in err and "pip install" in err
    assert "Traceback" not in err


def test_bench_delegates(monkeypatch, capsys):
    calls = []
    fake = types.ModuleType("apc_env.app.bench")
    fake.run_bench = lambda quick: calls.append(quick)
    monkeypatch.setitem(sys.modules, "apc_env.app.bench", fake)
    assert run(["bench", "--quick"], capsys)[0] == 0
    assert run(["bench"], capsys)[0] == 0
    assert calls == [True, False]


def test_parser_defaults():
    args = build_parser().parse_args(["leaderboard", "--out", "lb"])
    assert args.scenarios is None and args.seeds is None and args.policies is None
    assert args.agents == [] and args.workers == 2 and args.progress is True
    args = build_parser().parse_args(["reproduce", "--out", "r"])
    assert args.seeds == [0, 1, 2, 3, 4]


# --------------------------------------------------------------------------- user errors: one line, before any work

def _one_line_error(argv, capsys, expected: str) -> None:
    code, out, err = run([str(a) for a in argv], capsys)
    assert code == 2, err
    assert err == f"{expected}\n", err
    assert out == ""


def test_negative_seeds_are_refused_before_any_work(tmp_path, capsys):
    _one_line_error(["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--seeds", "-1"], capsys,
                    "apc-bench evaluate: error: --seeds: must be non-negative integers, got -1")
    _one_line_error(["leaderboard", "--seeds", "0", "-3", "--out", tmp_path / "lb"], capsys,
                    "apc-bench leaderboard: error: --seeds: must be non-negative integers, got -3")
    _one_line_error(["reproduce", "--seeds", "-2", "--out", tmp_path / "r"], capsys,
                    "apc-bench reproduce: error: --seeds: must be non-negative integers, got -2")
    assert not any(tmp_path.iterdir())  # nothing was started


def test_leaderboard_says_when_the_shipped_agents_are_left_out(tmp_path, capsys, monkeypatch):
    """Without torch the default leaderboard runs the baselines alone, and says so in one line (a Python
    without the training extra otherwise loses five of its 17 policies silently)."""
    import apc_env.app.leaderboard as lb

    real_find_spec = lb.importlib.util.find_spec
    monkeypatch.setattr(lb.importlib.util, "find_spec",
                        lambda name, *a: None if name == "torch" else real_find_spec(name, *a))
    assert lb.shipped_agents() == []
    code, out, err = run(["leaderboard", "--seeds", "0", "-3", "--out", str(tmp_path / "lb")], capsys)
    assert code == 2 and out == ""
    assert err.splitlines()[0].startswith("note: the shipped agents are left out: torch is not installed"), err
    assert "pip install torch==2.13.0" in err.splitlines()[0]
    monkeypatch.undo()
    code, _, err = run(["leaderboard", "--seeds", "0", "-3", "--out", str(tmp_path / "lb")], capsys)
    assert "note:" not in err


def _unwritable(tmp_path):
    """A folder that cannot be written (root ignores permission bits: then a path under /sys)."""
    import os

    if os.geteuid() == 0:
        return Path("/sys/apc_bench_cannot_write_here")
    ro = tmp_path / "read_only"
    ro.mkdir()
    ro.chmod(0o500)
    return ro / "sub"


def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    bad = _unwritable(tmp_path)
    short = ["--scenario", "paper_13", *SHORT]
    cases = [
        (["evaluate", "--policy", "ccl", *short, "--out", a_file / "x.json"],
         f"apc-bench evaluate: error: --out: {a_file / 'x.json'}: {a_file} is a file, so no folder can be made there"),
        (["evaluate", "--policy", "ccl", *short, "--out", tmp_path],
         f"apc-bench evaluate: error: --out: {tmp_path} is a folder: give the name of a file to write, "
         f"e.g. {tmp_path / 'results.json'}"),
        (["leaderboard", "--scenarios", "paper_13", "--out", a_file],
         f"apc-bench leaderboard: error: --out {a_file}: an existing file, not a folder"),
        (["reproduce", "--out", a_file], f"apc-bench reproduce: error: --out: {a_file} is a file: give a folder to "
                                         "write the outputs into"),
        (["train", "--algo", "ppo", "--out", a_file], f"apc-bench train: error: {a_file}: an existing file, not a run folder"),
    ]
    for argv, message in cases:
        _one_line_error(argv, capsys, message)
    for argv in (["evaluate", "--policy", "ccl", *short, "--out", bad / "x.json"],
                 ["leaderboard", "--scenarios", "paper_13", "--out", bad],
                 ["reproduce", "--out", bad]):
        code, _, err = run([str(a) for a in argv], capsys)
        assert code == 2 and err.count("\n") == 1 and "cannot write in" in err, err


def test_agents_that_cannot_act_or_load_are_one_line(tmp_path, capsys):
    shipped = Path(__file__).resolve().parent.parent / "models"
    if not (shipped / "ppo_residual_teq_ccl" / "seed1" / "model").is_dir():
        pytest.skip("no shipped models")
    ppo = shipped / "ppo_residual_teq_ccl" / "seed1"
    _one_line_error(["evaluate", "--policy", ppo, "--scenario", "test_easy_4x2"], capsys,
                    f"apc-bench evaluate: error: --policy {ppo}: a single-agent policy for 9 turbines cannot act on "
                    "test_easy_4x2 (8 turbines): give a scenario of the farm size it was trained on, or use a "
                    "parameter-shared (ppo-ma) agent")
    no_config = tmp_path / "no_config"
    shutil.copytree(ppo / "model", no_config)
    (no_config / "config.yaml").unlink()
    _one_line_error(["evaluate", "--policy", no_config, "--scenario", "test_ccl_agc"], capsys,
                    f"apc-bench evaluate: error: --policy: {no_config}: not a model folder: config.yaml is missing "
                    "(the run's config.yaml must be saved with the model)")
    old = tmp_path / "old.zip"
    with zipfile.ZipFile(old, "w") as z:
        z.writestr("data", "{}")
    _one_line_error(["leaderboard", "--agents", old, "--out", tmp_path / "lb"], capsys,
                    f"apc-bench leaderboard: error: --agents: {old}: an SB3 model zip (apc-bench 0.1 format), which can "
                    f"carry pickled code and is not loaded; if you trust it, convert it once: apc-bench convert-model "
                    f"{old} --out DIR")
    _one_line_error(["leaderboard", "--agents", f"../../../x={ppo}", "--out", tmp_path / "lb"], capsys,
                    "apc-bench leaderboard: error: --agents: policy name '../../../x' is not a plain name: use letters, "
                    "digits, _, - and . (not first), at most 64 characters (it names files of the results)")
    assert not (tmp_path / "lb").exists()


def test_debug_shows_the_traceback(capsys):
    from apc_env.app.cli import UsageError

    with pytest.raises(UsageError, match="non-negative") as raised:
        main(["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--seeds", "-1", "--debug"])
    assert isinstance(raised.value.__cause__, ValueError)


def test_a_bug_is_still_a_traceback(monkeypatch, capsys):
    import apc_env.app.specs as specs

    def broken(*args, **kwargs):
        raise ValueError("a bug, not a user error")

    monkeypatch.setattr(specs, "evaluate", broken)
    with pytest.raises(ValueError, match="a bug"):  # raised during the work: not turned into a one-line error
        main(["evaluate", "--policy", "ccl", "--scenario", "paper_13", *SHORT])
