"""Ctrl-C in the leaderboard: a real SIGINT to the process group of ``apc-bench leaderboard``.

As a terminal sends it, the signal reaches the parent and its spawned workers. The command
must end within a few seconds with exit code 130, keep every finished run's JSON, leave no
worker behind, and say how to continue; ``--resume`` then runs only what is missing and
writes the same tables as an uninterrupted run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from apc_env.app.leaderboard import run_leaderboard
from apc_env.scenario import load_scenario

POLICIES = ["uniform", "proportional", "ccl", "ccl_tcl"]
"""Named, not the default (which adds the shipped agents): four quick baselines."""

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory):
    """Four short versions of paper_13, each of its own length: with POLICIES, four jobs (one per episode
    length, the four policies in one env) of a few seconds each."""
    tmp = tmp_path_factory.mktemp("interrupt")
    paths = []
    for name, length_s in (("int_a", 40), ("int_b", 36), ("int_c", 32), ("int_d", 28)):
        data = load_scenario("paper_13", episode_s=length_s, eval_start_s=15, signal_start_s=5).to_dict()
        data["name"] = name
        path = tmp / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data))
        paths.append(str(path))
    return paths


def _group_gone(pgid: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_sigint_stops_within_seconds_keeps_results_and_resume_completes(scenarios, tmp_path):
    out = tmp_path / "lb"
    argv = ["leaderboard", "--scenarios", *scenarios, "--seeds", "0", "1", "--workers", "2", "--no-progress",
            "--policies", *POLICIES, "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    # SIGINT as a terminal's child gets it: a test before this one in the same worker process may have left it
    # ignored (the CLI ignores a second Ctrl-C after handling one), and an ignored signal is inherited
    proc = subprocess.Popen([sys.executable, "-m", "apc_env.app.cli", *argv], cwd=ROOT, env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list(out.glob("runs/*/*.json")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    sent = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    took = time.monotonic() - sent
    assert proc.returncode == 130, err
    assert took < 5.0, f"took {took:.1f} s to stop"
    assert _group_gone(proc.pid, 5.0), "a worker outlived the command"
    assert "Traceback" not in err
    assert "interrupted:" in err and f"continue with: apc-bench {' '.join(argv)} --resume" in err
    kept = sorted(p.name for p in out.glob("runs/*/*.json"))
    assert kept and len(kept) % 8 == 0 and len(kept) < 32  # whole jobs (4 policies x 2 seeds) of those that finished
    assert not (out / "results.csv").exists()

    resumed = run_leaderboard(scenarios, [0, 1], POLICIES, out, workers=1, progress=False, resume=True)
    straight = run_leaderboard(scenarios, [0, 1], POLICIES, tmp_path / "straight", workers=1, progress=False)
    assert resumed == straight
    for name in ("results.csv", "leaderboard.md"):
        assert (out / name).read_text() == (tmp_path / "straight" / name).read_text()
