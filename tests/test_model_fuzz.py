"""Seeded fuzzing of the model and checkpoint formats: every mutation is refused in one line or acts finitely.

A shipped model folder (``models/ars_residual_teq_ccl_ff/seed1/model``) and the checkpoint of a
tiny PPO run are mutated at random (seeded): files truncated, bytes flipped, files swapped
for one another, size fields edited in place (the safetensors header's length and a
tensor's shape and offsets, the zip sizes and the ``.npy`` headers inside an ``.npz``, the
numbers of ``model.json`` and ``state.json``, the values of ``config.yaml``), and arrays or
tensors rewritten well-formed but wrong (another shape or dtype, a NaN, an infinity, a
huge or negative value), which only the checks of values and shapes can catch.
Each mutated folder is loaded (``agents.loading.load_policy``; a checkpoint through
``agents.checkpoint.read`` and ``restore`` into a PPO model of its run) and must either be
refused with a :class:`~agents.safefiles.ModelFileError` of one short line, or give a
policy whose actions on a real observation are finite (a restored checkpoint's env steps
finitely). Any other exception, a hang or a large allocation fails the test.

The mutations run in a subprocess whose address space is limited to its size after the
imports plus 1 GiB (``RLIMIT_AS``), so an allocation the limits should have stopped ends as
a MemoryError, which fails the test; it reports each load's time and how far the mutations
raised the process's peak resident memory above its level after the warm-up, which must
stay under 5 s and 512 MiB (the level itself, imports included, differs between machines:
0.5 GB here, 1.08 GB on the CI machine). ``python tests/test_model_fuzz.py
--models N --checkpoints M --seed S --run RUN`` runs it by hand (RUN: a finished tiny PPO run).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

HERE = Path(__file__).resolve().parent
SHIPPED = HERE.parent / "models" / "ars_residual_teq_ccl_ff" / "seed1" / "model"
SEED = 20251224
MAX_MESSAGE = 400
"""The longest one-line refusal accepted."""
MAX_SECONDS = 5.0
MAX_RSS_GROWTH_BYTES = 1 << 29
ADDRESS_MARGIN = 1 << 30
"""The address space the fuzz process may add to what its imports and a first load took."""

# ---------------------------------------------------------------------------- mutations


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


def _pick(rng: np.random.Generator, items: list[Any]) -> Any:
    return items[int(rng.integers(len(items)))]


def _truncate(folder: Path, rng: np.random.Generator) -> str:
    path = _pick(rng, _files(folder))
    data = path.read_bytes()
    n = int(rng.integers(0, max(len(data), 1)))
    path.write_bytes(data[:n])
    return f"truncate {path.relative_to(folder)} to {n} of {len(data)} bytes"


def _flip(folder: Path, rng: np.random.Generator) -> str:
    path = _pick(rng, _files(folder))
    data = bytearray(path.read_bytes())
    if not data:
        return f"flip nothing in the empty {path.relative_to(folder)}"
    where = rng.integers(0, len(data), int(rng.integers(1, 9)))
    for i in where:
        data[i] ^= 1 << int(rng.integers(0, 8))
    path.write_bytes(bytes(data))
    return f"flip bytes {sorted(int(i) for i in where)} of {path.relative_to(folder)}"


def _swap(folder: Path, rng: np.random.Generator) -> str:
    files = _files(folder)
    a, b = rng.choice(len(files), 2, replace=False)
    a, b = files[a], files[b]
    if rng.random() < 0.5:
        shutil.copy(b, a)
        return f"copy {b.relative_to(folder)} over {a.relative_to(folder)}"
    da, db = a.read_bytes(), b.read_bytes()
    a.write_bytes(db)
    b.write_bytes(da)
    return f"swap {a.relative_to(folder)} and {b.relative_to(folder)}"


def _big(rng: np.random.Generator) -> int:
    return _pick(rng, [0, 1, 2, 3, 7, 31, 255, 4096, 65537, 10**6, 2**31 - 1, 2**32, 10**9, 2**62, 10**12])


def _safetensors_field(path: Path, rng: np.random.Generator) -> str:
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    if rng.random() < 0.3:
        value = _pick(rng, [0, 1, 7, n - 1, n + 1, n * 2, 2**31, 2**63 - 1, _big(rng)]) % 2**64
        path.write_bytes(value.to_bytes(8, "little") + data[8:])
        return f"{path.name}: header length {n} -> {value}"
    header = json.loads(data[8 : 8 + n])
    names = sorted(k for k in header if k != "__metadata__")
    name = names[int(rng.integers(len(names)))]
    entry = header[name]
    if rng.random() < 0.5 and entry["shape"]:
        i = int(rng.integers(len(entry["shape"])))
        entry["shape"][i] = _big(rng)
        what = f"shape[{i}]"
    else:
        i = int(rng.integers(2))
        entry["data_offsets"][i] = max(entry["data_offsets"][i] + _pick(rng, [-4, -1, 1, 4]) * _big(rng), 0)
        what = f"data_offsets[{i}]"
    raw = json.dumps(header).encode()
    path.write_bytes(len(raw).to_bytes(8, "little") + raw + data[8 + n :])
    return f"{path.name}: tensor {name} {what} -> {entry}"


def _zip_field(path: Path, rng: np.random.Generator) -> str:
    """Edit a compressed or uncompressed size (or the CRC) of a member, in its local header or the directory."""
    data = bytearray(path.read_bytes())
    local = [i for i in range(len(data) - 4) if data[i : i + 4] == b"PK\x03\x04"]
    central = [i for i in range(len(data) - 4) if data[i : i + 4] == b"PK\x01\x02"]
    if rng.random() < 0.5 and local:
        at = _pick(rng, local) + _pick(rng, [14, 18, 22])  # crc, compressed, uncompressed size
    elif central:
        at = _pick(rng, central) + _pick(rng, [16, 20, 24, 42])  # crc, sizes, local header offset
    else:
        return f"{path.name}: no zip header to edit"
    value = _big(rng) % 2**32
    data[at : at + 4] = value.to_bytes(4, "little")
    path.write_bytes(bytes(data))
    return f"{path.name}: zip field at byte {at} -> {value}"


def _npy_field(path: Path, rng: np.random.Generator) -> str:
    """Rewrite one member's .npy header with another shape (its data unchanged)."""
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    name = sorted(members)[int(rng.integers(len(members)))]
    raw = members[name]
    import io

    stream = io.BytesIO(raw)
    version = np.lib.format.read_magic(stream)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read(stream)
    data = raw[stream.tell() :]
    new = tuple(_big(rng) for _ in range(max(len(shape), 1))) if rng.random() < 0.5 else (*shape, _big(rng))
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": fortran,
                                                "shape": new})
    members[name] = out.getvalue() + data
    with zipfile.ZipFile(path, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    return f"{path.name}: member {name} shape {shape} -> {new}"


def _json_field(path: Path, rng: np.random.Generator) -> str:
    """Set a random number (or list of numbers) in a JSON file to a large, zero, negative or odd value."""
    data = json.loads(path.read_text())
    spots: list[tuple[Any, Any]] = []

    def walk(node: Any) -> None:
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, value in items:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                spots.append((node, key))
            elif isinstance(value, (dict, list)):
                walk(value)

    walk(data)
    if not spots:
        return f"{path.name}: no number to edit"
    node, key = spots[int(rng.integers(len(spots)))]
    old = node[key]
    node[key] = _pick(rng, [_big(rng), -_big(rng), 0.5, 1e300, "abc", None, [1, 2], True])
    path.write_text(json.dumps(data))
    return f"{path.name}: {key} {old} -> {node[key]!r}"


def _yaml_field(path: Path, rng: np.random.Generator) -> str:
    text = path.read_text()
    lines = [i for i, line in enumerate(text.splitlines()) if ": " in line and line.startswith("  ")]
    i = _pick(rng, lines)
    all_lines = text.splitlines()
    key = all_lines[i].split(":")[0]
    value = _pick(rng, [str(_big(rng)), f"[{_big(rng)}]", f"[{_big(rng)}, {_big(rng)}]", "-1", ".nan", ".inf", "abc",
                        "[]", "{}", "null", "1e400"])
    all_lines[i] = f"{key}: {value}"
    path.write_text("\n".join(all_lines) + "\n")
    return f"{path.name}: {key.strip()} -> {value}"


def _size_field(folder: Path, rng: np.random.Generator) -> str:
    files = _files(folder)
    path = files[int(rng.integers(len(files)))]
    editors = {".safetensors": _safetensors_field, ".json": _json_field, ".yaml": _yaml_field}
    if path.suffix == ".npz":
        return (_zip_field if rng.random() < 0.5 else _npy_field)(path, rng)
    return editors[path.suffix](path, rng)


def _edited(value: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """A well-formed array that a loader must still check: another shape of the same data, another dtype,
    or NaN, infinite, huge or negative values."""
    choice = int(rng.integers(6))
    if choice == 0 and value.size > 1:
        return value.reshape(-1)[::-1].reshape(value.shape[::-1]).copy() if value.ndim > 1 else value[:-1], "reshaped"
    if choice == 1:
        return value.reshape(-1).copy(), "flattened"
    if choice == 2:
        return value.astype(np.float32 if value.dtype != np.float32 else np.float64), "another dtype"
    if value.dtype.kind != "f":
        return np.zeros((3, *value.shape), value.dtype), "stacked"
    out = value.copy()
    if out.size:
        out.reshape(-1)[int(rng.integers(out.size))] = _pick(rng, [np.nan, np.inf, -np.inf, 1e308, -1.0, 0.0])
    return out, "a value replaced"


def _values(folder: Path, rng: np.random.Generator) -> str:
    """Rewrite an .npz member or a safetensors tensor with a well-formed but wrong value (see :func:`_edited`)."""
    files = [p for p in _files(folder) if p.suffix in (".npz", ".safetensors")]
    path = _pick(rng, files)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as d:
            arrays = {k: d[k] for k in d.files}
        name = _pick(rng, sorted(arrays))
        arrays[name], how = _edited(arrays[name], rng)
        np.savez(path, **arrays)
    else:
        import torch
        from safetensors.torch import load_file, save_file

        tensors = load_file(path)
        name = _pick(rng, sorted(tensors))
        value, how = _edited(tensors[name].numpy(), rng)
        tensors[name] = torch.from_numpy(np.ascontiguousarray(value))
        save_file(tensors, str(path))
    return f"{path.relative_to(folder)}: {name} {how}"


MUTATIONS = (_truncate, _flip, _swap, _size_field, _values)


# ---------------------------------------------------------------------------- one load


class _Timeout(Exception):
    pass


def _on_alarm(signum, frame):
    raise _Timeout


def _outcome(load, check) -> tuple[str, str]:
    """``("refused" | "loaded" | "FAILED", detail)`` of one load (10 s alarm: a hang fails, it does not block)."""
    from agents.safefiles import ModelFileError

    signal.signal(signal.SIGALRM, _on_alarm)
    signal.alarm(10)
    try:
        result = load()
        signal.alarm(0)
        problem = check(result)
        return ("FAILED", problem) if problem else ("loaded", "")
    except ModelFileError as err:
        signal.alarm(0)
        message = str(err)
        if "\n" in message or len(message) > MAX_MESSAGE:
            return "FAILED", f"a refusal of {len(message)} characters over {message.count(chr(10)) + 1} lines"
        return "refused", message
    except _Timeout:
        return "FAILED", "no answer within 10 s"
    except BaseException as err:  # noqa: BLE001 - any other exception is the failure this test looks for
        signal.alarm(0)
        return "FAILED", f"{type(err).__name__}: {str(err)[:300]}"


def _mutated_loads(n: int, rng: np.random.Generator, source: Path, prefix: Path, label: str,
                   load: Callable[[Path], Any], check: Callable[[Any], str]) -> list[dict[str, Any]]:
    """``n`` copies of ``source``, each mutated once (a seeded draw of :data:`MUTATIONS`), loaded and checked
    (:func:`_outcome`), timed from the load on; the copy is removed after its try."""
    out = []
    for k in range(n):
        folder = prefix.with_name(f"{prefix.name}_{k}")
        shutil.copytree(source, folder)
        what = MUTATIONS[int(rng.integers(len(MUTATIONS)))](folder, rng)
        t0 = time.perf_counter()
        kind, detail = _outcome(lambda: load(folder), check)
        out.append({"what": label + what, "kind": kind, "detail": detail, "seconds": time.perf_counter() - t0})
        shutil.rmtree(folder)
    return out


def fuzz_models(n: int, seed: int, work: Path) -> list[dict[str, Any]]:
    """``n`` mutations of the shipped folder, each loaded as a policy and asked to act."""
    import gymnasium as gym

    from agents.loading import load_policy
    from apc_env.evaluation import ENV_ID

    env = gym.make(ENV_ID, scenario="test_ccl_agc")
    layout = env.unwrapped.obs_layout
    obs = np.stack([env.reset(seed=s)[0] for s in range(3)]).astype(np.float32)
    load_policy(SHIPPED, layout)  # imports and first-call costs, outside the timed loads

    def acts(policy: Any) -> str:
        action, _ = policy.predict(obs, episode_start=np.ones(len(obs), bool))
        ok = np.shape(action) == (len(obs), layout.n_turbines) and np.isfinite(action).all()
        return "" if ok else f"acts with {np.shape(action)} non-finite or misshapen actions"

    return _mutated_loads(n, np.random.default_rng(seed), SHIPPED, work / "model", "",
                          lambda folder: load_policy(folder, layout), acts)


def fuzz_checkpoint(n: int, seed: int, run: Path, work: Path) -> list[dict[str, Any]]:
    """``n`` mutations of a tiny PPO run's checkpoint, each read, restored into the run's model and stepped."""
    from agents import checkpoint, ppo
    from agents.common import make_env
    from agents.runner import Run, normalize
    from agents.train import resolve_args

    (ckpt,) = sorted((run / "checkpoints").glob("step_*"))
    args = resolve_args("ppo", run / "config.yaml")
    env, _ = make_env(args)
    model = ppo.make_model(args, normalize(Run("ppo", args, work / "scratch"), env), None)
    checkpoint.restore(checkpoint.read(ckpt, args), model)  # first-call costs, outside the timed loads

    def resumes(ck: Any) -> str:
        checkpoint.restore(ck, model)
        actions, _ = model.predict(model._last_obs, deterministic=True)
        obs, rewards, _, _ = model.get_env().step(actions)
        ok = np.isfinite(actions).all() and np.isfinite(obs).all() and np.isfinite(rewards).all()
        return "" if ok else "a restored run acts or steps non-finitely"

    return _mutated_loads(n, np.random.default_rng(seed + 1), ckpt, work / "ckpt", "checkpoint ",
                          lambda folder: checkpoint.read(folder, args), resumes)


def _vm_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


def run_fuzz(n_models: int, n_checkpoints: int, seed: int, run: Path | None) -> dict[str, Any]:
    """Both fuzzers in this process under an address-space limit (see the module docstring); the summary."""
    import torch

    torch.set_num_threads(1)
    import agents.checkpoint  # noqa: F401 - the imports count in the baseline, not against the margin
    import agents.loading  # noqa: F401

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        results = []
        limit = None
        if n_models:
            fuzz_models(1, seed, work)  # warm-up (first-call costs), then the limit
        if hasattr(resource, "RLIMIT_AS"):
            limit = _vm_bytes() + ADDRESS_MARGIN
            resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        t0 = time.perf_counter()
        results += fuzz_models(n_models, seed, work)
        if n_checkpoints and run is not None:
            results += fuzz_checkpoint(n_checkpoints, seed, run, work)
        loop = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    kinds = {k: sum(r["kind"] == k for r in results) for k in ("refused", "loaded", "FAILED")}
    worst = max(results, key=lambda r: r["seconds"])
    return {"counts": kinds, "loop_seconds": loop, "worst_seconds": worst["seconds"], "worst": worst["what"], "peak_rss_bytes": rss,
            "rss_before_bytes": rss0, "address_limit_bytes": limit,
            "failures": [r for r in results if r["kind"] == "FAILED"],
            "refusals": sorted({r["detail"].split(": ", 1)[-1][:60] for r in results if r["kind"] == "refused"})[:20]}


def _in_subprocess(n_models: int, n_checkpoints: int, run: Path | None, timeout: float) -> dict[str, Any]:
    argv = [sys.executable, __file__, "--models", str(n_models), "--checkpoints", str(n_checkpoints), "--seed", str(SEED)]
    if run is not None:
        argv += ["--run", str(run)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=HERE.parent)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _check(summary: dict[str, Any]) -> None:
    print(json.dumps({k: v for k, v in summary.items() if k != "refusals"}, indent=1))
    assert not summary["failures"], summary["failures"][:5]
    assert summary["counts"]["refused"] > 0 and summary["counts"]["loaded"] > 0, summary["counts"]
    assert summary["worst_seconds"] < MAX_SECONDS, summary["worst"]
    growth = summary["peak_rss_bytes"] - summary["rss_before_bytes"]
    assert growth < MAX_RSS_GROWTH_BYTES, (growth, summary["peak_rss_bytes"], summary["rss_before_bytes"])


# ---------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A finished tiny PPO run (128 steps, one checkpoint): what the checkpoint fuzzer mutates."""
    import torch

    from _tiny import tiny_config
    from agents.train import train

    quick = {"episode_s": 10.0, "signal_start_s": 2.0, "eval_start_s": 2.0}
    tmp = tmp_path_factory.mktemp("fuzz_run")
    config = tiny_config("ppo", tmp, total_timesteps=128, eval_every=10**6, checkpoint_every=10**6,
                         eval_seeds=[10000], scenario_overrides=quick, eval_overrides=quick)
    threads = torch.get_num_threads()
    try:
        return train("ppo", config, tmp / "run", progress=False).parent
    finally:  # training sets torch's threads and determinism for the process: leave them as they were
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(False)


@pytest.mark.skipif(not SHIPPED.is_dir(), reason="no shipped model")
def test_fuzzed_folders_are_refused_in_one_line_or_act_finitely(tiny_run):
    """200 seeded mutations (150 of the shipped folder, 50 of a checkpoint) under an address-space limit."""
    _check(_in_subprocess(150, 50, tiny_run, timeout=600))


@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED.is_dir(), reason="no shipped model")
def test_fuzzed_folders_many(tiny_run):
    """The same with 3,000 mutations (2,000 of the folder, 1,000 of the checkpoint)."""
    _check(_in_subprocess(2000, 1000, tiny_run, timeout=3600))


if __name__ == "__main__":
    import argparse

    sys.path.insert(0, str(HERE))
    parser = argparse.ArgumentParser(description="Fuzz the model and checkpoint formats (see the module docstring).")
    parser.add_argument("--models", type=int, default=150)
    parser.add_argument("--checkpoints", type=int, default=50)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--run", type=Path, default=None, help="a finished tiny PPO run folder")
    ns = parser.parse_args()
    os.environ.setdefault("PYTHONHASHSEED", "0")
    print(json.dumps(run_fuzz(ns.models, ns.checkpoints, ns.seed, ns.run)))
