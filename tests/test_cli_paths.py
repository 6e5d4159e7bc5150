"""Paths from the command line: each bad one is one line and exit code 2, before any work.

Too long a path (``OSError: File name too long`` once), a FIFO (a hang once), ``/dev/zero``
(memory once), ``/etc/passwd`` (its content in the message once), a scenario file too large,
``--out /dev/full`` (refused once only after the whole episode), and an episode too long for
this machine's memory (the guard's message once came as a traceback). Results are written to a
temporary file and renamed: a failed write leaves the previous file whole and nothing else.
"""

from __future__ import annotations

import errno
import json
import os
import signal
from contextlib import contextmanager
from pathlib import Path

import pytest

from apc_env import safeio
from apc_env.app.cli import main
from apc_env.safeio import OutputWriteError, atomic_output, write_atomic

LONG = "a" * 5000
TOO_LONG = f"a path of 5000 characters (at most 1024): {'a' * 37}..."
SHORT = ["--set", "episode_s=30", "--set", "eval_start_s=10", "--set", "signal_start_s=10"]


@contextmanager
def _within(seconds: int):
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""
    def _hung(*_):
        raise AssertionError(f"still running after {seconds} s: a hang")

    previous = signal.signal(signal.SIGALRM, _hung)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _error(argv, capsys, printed: bool = False) -> str:
    """The one line a command prints (asserting exit code 2, no traceback, and nothing on stdout unless
    ``printed``: the work was done and its table printed)."""
    with _within(20):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
    out, err = capsys.readouterr()
    assert code == 2, err
    assert (out != "") == printed and err.count("\n") == 1 and "Traceback" not in err, err
    return err.rstrip("\n")


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "scenario.yaml"
    os.mkfifo(path)
    return path


def test_paths_too_long_for_any_file_system(tmp_path, capsys):
    cases = {
        ("evaluate", "--policy", LONG, "--scenario", "paper_13"): "apc-bench evaluate: error: --policy: ",
        ("evaluate", "--policy", "ccl", "--scenario", LONG): "apc-bench evaluate: error: --scenario: ",
        ("evaluate", "--policy", "ccl", "--scenario", "paper_13", "--out", LONG): "apc-bench evaluate: error: --out: ",
        ("leaderboard", "--scenarios", LONG, "--out", tmp_path / "lb"): "apc-bench leaderboard: error: --scenarios: ",
        ("leaderboard", "--agents", LONG, "--out", tmp_path / "lb"): "apc-bench leaderboard: error: --agents: ",
        ("leaderboard", "--out", LONG): "apc-bench leaderboard: error: --out: ",
        ("reproduce", "--out", LONG): "apc-bench reproduce: error: --out: ",
        ("train", "--algo", "ppo", "--config", LONG, "--out", tmp_path / "r"): "apc-bench train: error: --config: ",
        ("convert-model", LONG, "--out", tmp_path / "m"): "apc-bench convert-model: error: MODEL.zip: ",
    }
    for argv, head in cases.items():
        assert _error(argv, capsys) == head + TOO_LONG
    name = "b" * 300
    assert _error(["evaluate", "--policy", "ccl", "--scenario", f"x/{name}.yaml"], capsys) == (
        f"apc-bench evaluate: error: --scenario: a file name of 305 bytes (at most 255): {'b' * 37}...")
    assert not any(tmp_path.iterdir())  # nothing was started


def test_files_that_are_not_regular_files_are_not_read(fifo, tmp_path, capsys):
    assert _error(["evaluate", "--policy", "ccl", "--scenario", fifo], capsys) == (
        f"apc-bench evaluate: error: scenario file '{fifo}': not a regular file (a FIFO); refusing to read it")
    assert _error(["evaluate", "--policy", "ccl", "--scenario", "/dev/zero"], capsys) == (
        "apc-bench evaluate: error: scenario file '/dev/zero': not a regular file (a character device); refusing to "
        "read it")
    plain = tmp_path / "plain_fifo"
    os.mkfifo(plain)  # no .yaml suffix: still read as a file, not taken for an unknown scenario name
    assert "not a regular file (a FIFO)" in _error(["leaderboard", "--scenarios", plain, "--out", tmp_path / "lb"], capsys)
    assert _error(["train", "--algo", "ppo", "--config", fifo, "--out", tmp_path / "r"], capsys) == (
        f"apc-bench train: error: --config: {fifo}: not a regular file (a FIFO, a device or a socket); refusing to "
        "read it")
    assert _error(["evaluate", "--policy", "/dev/zero", "--scenario", "paper_13"], capsys) == (
        "apc-bench evaluate: error: --policy: /dev/zero: not a saved agent (a FIFO, a device or a socket, not a folder)")
    assert not (tmp_path / "lb").exists() and not (tmp_path / "r").exists()


def test_a_signal_file_a_scenario_names_is_read_as_a_scenario_is(fifo, tmp_path, capsys):
    import yaml

    from apc_env.scenario import load_scenario

    data = load_scenario("paper_13").to_dict()
    cases = {fifo: "not a regular file (a FIFO); refusing to read it", Path("/dev/zero"): "not a regular file (a "
             "character device); refusing to read it"}
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(17 << 20)  # sparse: 17 MiB that take no disk
    cases[big] = "17,825,792 bytes, more than the 16,777,216 allowed"
    for signal_file, reason in cases.items():
        data["reference"]["signal"] = {"kind": "csv", "path": str(signal_file)}
        path = tmp_path / "with_csv.yaml"
        path.write_text(yaml.safe_dump(data))
        assert _error(["evaluate", "--policy", "ccl", "--scenario", path], capsys) == (
            f"apc-bench evaluate: error: scenario 'paper_13': reference.signal: signal kind 'csv': path: signal file "
            f"'{signal_file}': {reason}")


def test_messages_never_carry_what_they_read(tmp_path, capsys):
    err = _error(["evaluate", "--policy", "ccl", "--scenario", "/etc/passwd"], capsys)
    assert err == ("apc-bench evaluate: error: scenario file '/etc/passwd': not a scenario file (a YAML mapping of "
                   "version, name, description, layout, ...): it holds a str")
    huge = tmp_path / "huge.yaml"
    huge.write_text("name: " + "x" * 2_000_000)
    assert _error(["evaluate", "--policy", "ccl", "--scenario", huge], capsys) == (
        f"apc-bench evaluate: error: scenario file '{huge}': 2,000,006 bytes, more than the 1,048,576 allowed")
    long_value = tmp_path / "long_value.yaml"
    long_value.write_text("version: 1\nname: " + "n" * 100_000 + "\n")
    err = _error(["evaluate", "--policy", "ccl", "--scenario", long_value], capsys)
    assert len(err) < 400 and err.startswith(f"apc-bench evaluate: error: scenario '{'n' * 61}...': "), err
    err = _error(["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--set", "episode_s=" + "9" * 5000], capsys)
    assert len(err) < 300 and err.startswith("apc-bench evaluate: error: --set: episode_s: a value that cannot be read"), err


def test_an_episode_too_long_for_memory_is_one_line(capsys):
    err = _error(["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--set", "episode_s=1000000000.0"], capsys)
    assert err.startswith("apc-bench evaluate: error: --set: evaluating paper_13 (1 episode of 1e+09 s, 9 turbines) "
                          "needs about "), err
    assert "GB available (MemAvailable)" in err


def test_an_output_that_is_not_a_regular_file_is_refused_before_the_episode(capsys):
    assert _error(["evaluate", "--policy", "ccl", "--scenario", "paper_13", "--out", "/dev/full"], capsys) == (
        "apc-bench evaluate: error: --out: /dev/full: not a regular file (a device, a FIFO or a socket): give the name "
        "of a new file or of a file to replace")


def test_a_failed_write_leaves_the_previous_results(tmp_path, capsys, monkeypatch):
    out = tmp_path / "uniform.json"
    out.write_text('{"previous": true}\n')

    def disk_full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(safeio.os, "fsync", disk_full)
    err = _error(["evaluate", "--policy", "uniform", "--scenario", "paper_13", *SHORT, "--out", out], capsys, True)
    assert err == f"apc-bench evaluate: error: cannot write {out} (No space left on device); it was left as it was"
    assert json.loads(out.read_text()) == {"previous": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["uniform.json"]  # no temporary file left


def test_atomic_output_is_whole_or_nothing(tmp_path):
    path = tmp_path / "sub" / "results.csv"
    write_atomic(path, "first\n")
    assert path.read_text() == "first\n" and oct(path.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    path.chmod(0o640)
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(path) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert path.read_text() == "first\n" and sorted(p.name for p in path.parent.iterdir()) == ["results.csv"]
    write_atomic(path, "second\n")
    assert path.read_text() == "second\n" and path.stat().st_mode & 0o777 == 0o640  # the mode it had
    link = tmp_path / "link.csv"
    link.symlink_to(path)
    write_atomic(link, "third\n")
    assert link.is_symlink() and path.read_text() == "third\n"  # the link's target replaced, the link kept
    for device in ("/dev/full", "/dev/null"):
        with pytest.raises(OutputWriteError, match=f"cannot write {device}: not a regular file"):
            write_atomic(device, "x")
    with pytest.raises(OutputWriteError, match="not a regular file \\(a folder\\)"):
        write_atomic(tmp_path, "x")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def test_path_texts_that_no_file_system_takes():
    for text, message in ((LONG, TOO_LONG), ("a\0b", "a path with a NUL character: 'a\\x00b'"),
                          ("d/" + "c" * 256, f"a file name of 256 bytes (at most 255): {'c' * 37}...")):
        with pytest.raises(ValueError) as err:
            safeio.check_path_text(text, "--x")
        assert str(err.value) == f"--x: {message}"
    safeio.check_path_text(str(Path.cwd() / "ok.yaml"), "--x")
