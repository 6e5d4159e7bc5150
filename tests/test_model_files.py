"""A model file never runs code: crafted pickles in every place of the format, through every loading path.

Each crafted file holds a pickle that creates a marker file when it is unpickled (the
control test shows that it does). They are planted in every place a model folder or a
checkpoint can hold something (model.json, config.yaml, policy.safetensors and its header,
vecnormalize.npz and its members, optimizers.safetensors, arrays.npz, state.json, extra
files), and SB3 zips of apc-bench 0.1 carry one in every ``data`` entry of PPO and SAC, a
new key, a non-JSON ``data``, each ``.pth`` member and an extra member. Each goes through
``agents.loading.load_policy`` and ``policy_info``, ``apc-bench evaluate --policy``,
``apc-bench leaderboard --agents``, ``apc-bench train --resume`` and ``apc-bench
convert-model``: refused with one line (exit code 2), and the marker never appears.

The second half holds the format to its bounds (``docs/model_format.md``), one test per family
of hostile folder: declared sizes (spaces, layers, parameter counts, safetensors and ``.npz``
headers, file sizes, nesting), file types (FIFOs, devices, folders, links out of the folder or
in a loop), values (NaN weights and statistics, negative variances, shapes and settings that
disagree with ``model.json`` and ``config.yaml``), checkpoints (settings, tensors, arrays,
generators, truncated and FIFO files, refused by ``train --resume`` before ``resuming ...``),
messages (bounded, never an expanded alias), and that a model reads nothing outside its folder.
``tests/test_model_fuzz.py`` adds seeded random mutations.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

import agents as agents_pkg  # noqa: E402
from _tiny import tiny_config  # noqa: E402
from agents import checkpoint  # noqa: E402
from agents.loading import load_policy, policy_info  # noqa: E402
from agents.safefiles import ModelFileError  # noqa: E402
from apc_env.app.cli import main  # noqa: E402
from apc_env.evaluation import ENV_ID  # noqa: E402

SHIPPED = Path(__file__).resolve().parent.parent / "models" / "ppo_residual_teq_ccl" / "seed1" / "model"
QUICK = {"episode_s": 10.0, "signal_start_s": 2.0, "eval_start_s": 2.0}


class _Bomb:
    """Unpickled, it calls ``open(path, "w")``: the marker file appears."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _pickle(marker: Path) -> bytes:
    return pickle.dumps(_Bomb(marker))


def _pth(marker: Path) -> bytes:
    buf = io.BytesIO()
    torch.save({"weight": _Bomb(marker)}, buf)
    return buf.getvalue()


def _b64(marker: Path) -> str:
    return base64.b64encode(_pickle(marker)).decode()


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "MARKER"
    yield path
    assert not path.exists(), "a crafted pickle was unpickled"


def test_the_payloads_are_live(tmp_path):
    """Control: each kind of payload does create the marker when something unpickles it."""
    m = tmp_path / "m"
    pickle.loads(_pickle(m)).close()
    assert m.exists()
    m.unlink()
    torch.load(io.BytesIO(_pth(m)), weights_only=False)
    assert m.exists()
    m.unlink()
    np.savez(tmp_path / "o.npz", a=np.array([_Bomb(m)], dtype=object))
    np.load(tmp_path / "o.npz", allow_pickle=True)["a"]
    assert m.exists()


# ---------------------------------------------------------------------------- model folders

def _json_edit(fn):
    def plant(folder: Path, marker: Path) -> None:
        data = json.loads((folder / "model.json").read_text())
        fn(data, marker)
        (folder / "model.json").write_text(json.dumps(data))
    return plant


def _npz_edit(**arrays):
    def plant(folder: Path, marker: Path) -> None:
        with np.load(folder / "vecnormalize.npz") as d:
            stats = {k: d[k] for k in d.files}
        stats.update({k: np.array([_Bomb(marker)], dtype=object) for k in arrays})
        np.savez(folder / "vecnormalize.npz", **stats)  # numpy pickles object arrays when saving
    return plant


def _npz_member(folder: Path, marker: Path) -> None:
    with zipfile.ZipFile(folder / "vecnormalize.npz", "a") as z:
        z.writestr("payload.pkl", _pickle(marker))


def _safetensors_metadata(folder: Path, marker: Path) -> None:
    tensors = load_file(folder / "policy.safetensors")
    save_file(tensors, str(folder / "policy.safetensors"), metadata={"payload": _b64(marker)})


def _safetensors_extra(folder: Path, marker: Path) -> None:
    tensors = load_file(folder / "policy.safetensors")
    tensors["__reduce__"] = torch.frombuffer(bytearray(_pickle(marker)), dtype=torch.uint8)
    save_file(tensors, str(folder / "policy.safetensors"))


def _config_line(line: str):
    def plant(folder: Path, marker: Path) -> None:
        text = (folder / "config.yaml").read_text().replace("  seed: 1\n", line.format(marker=marker, b64=_b64(marker)))
        (folder / "config.yaml").write_text(text)
    return plant


def _write(name: str, content):
    def plant(folder: Path, marker: Path) -> None:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(content(marker))
    return plant


MODEL_PLANTS = {
    "model.json is a pickle": _write("model.json", _pickle),
    "model.json has a new key": _json_edit(lambda d, m: d.update(payload={":serialized:": _b64(m)})),
    "model.json has a pickle for a shape": _json_edit(lambda d, m: d.update(observation_shape=_b64(m))),
    "config.yaml has a python tag": _config_line("  seed: !!python/object/apply:builtins.open ['{marker}', 'w']\n"),
    "config.yaml has a new key": _config_line("  seed: 1\n  payload: !!binary {b64}\n"),
    "config.yaml is a pickle": _write("config.yaml", _pickle),
    "policy.safetensors is a pickle": _write("policy.safetensors", _pickle),
    "policy.safetensors is a torch .pth": _write("policy.safetensors", _pth),
    "policy.safetensors has a pickle in its header": _safetensors_metadata,
    "policy.safetensors has an extra tensor": _safetensors_extra,
    "vecnormalize.npz has an object array": _npz_edit(obs_mean=True),
    "vecnormalize.npz has a new object array": _npz_edit(payload=True),
    "vecnormalize.npz has a pickled member": _npz_member,
    "vecnormalize.npz is a pickle": _write("vecnormalize.npz", _pickle),
    "an extra file: data": _write("data", _pickle),
    "an extra file: policy.pth": _write("policy.pth", _pth),
    "an extra file: payload.pkl": _write("payload.pkl", _pickle),
    "an extra folder": _write("extra/payload.pkl", _pickle),
}


def _planted(tmp_path: Path, name: str, plant, marker: Path) -> Path:
    folder = tmp_path / name.replace(" ", "_").replace(":", "").replace(".", "_")
    shutil.copytree(SHIPPED, folder / "model")
    plant(folder / "model", marker)
    return folder


def _cli(argv, capsys) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    _, err = capsys.readouterr()
    return code, err


@pytest.mark.skipif(not SHIPPED.is_dir(), reason="no shipped model")
def test_crafted_model_folders_are_refused_by_every_loading_path(tmp_path, marker, capsys):
    layout = gym.make(ENV_ID, scenario="test_ccl_agc").unwrapped.obs_layout
    for name, plant in MODEL_PLANTS.items():
        folder = _planted(tmp_path, name, plant, marker)
        for load in (lambda: load_policy(folder, layout), lambda: policy_info(folder)):
            with pytest.raises(ModelFileError) as refused:
                load()
            assert "\n" not in str(refused.value), name
        for argv in (["evaluate", "--policy", folder, "--scenario", "test_ccl_agc"],
                     ["leaderboard", "--agents", folder, "--out", tmp_path / "lb"]):
            code, err = _cli(argv, capsys)
            assert code == 2 and err.count("\n") == 1 and "error:" in err and "Traceback" not in err, (name, err)
        assert not marker.exists(), name
    assert not (tmp_path / "lb").exists()  # refused before any work


@pytest.mark.skipif(not SHIPPED.is_dir(), reason="no shipped model")
def test_an_intact_copy_loads(tmp_path):
    folder = _planted(tmp_path, "intact", lambda folder, marker: None, tmp_path / "m")
    assert policy_info(folder)["algo"] == "ppo"


# ---------------------------------------------------------------------------- checkpoints

@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A finished tiny PPO run (128 steps, checkpoint at 128) and its config."""
    from agents.train import train

    tmp = tmp_path_factory.mktemp("crafted_run")
    config = tiny_config("ppo", tmp, total_timesteps=128, eval_every=10**6, checkpoint_every=10**6,
                         eval_seeds=[10000], scenario_overrides=QUICK, eval_overrides=QUICK)
    torch.set_num_threads(1)
    model = train("ppo", config, tmp / "run", progress=False)
    return config, model.parent


def _in_checkpoint(target: str, plant):
    def apply(ckpt: Path, marker: Path) -> None:
        plant(ckpt / target if target else ckpt, marker)
    return apply


def _state_edit(fn):
    def plant(ckpt: Path, marker: Path) -> None:
        state = json.loads((ckpt / "state.json").read_text())
        fn(state, marker)
        (ckpt / "state.json").write_text(json.dumps(state))
    return plant


def _arrays_object(ckpt: Path, marker: Path) -> None:
    with np.load(ckpt / "arrays.npz") as d:
        arrays = {k: d[k] for k in d.files}
    arrays[sorted(arrays)[0]] = np.array([_Bomb(marker)], dtype=object)
    np.savez(ckpt / "arrays.npz", **arrays)


def _tensors_metadata(ckpt: Path, marker: Path) -> None:
    save_file(load_file(ckpt / "optimizers.safetensors"), str(ckpt / "optimizers.safetensors"),
              metadata={"payload": _b64(marker)})


CHECKPOINT_PLANTS = {
    "state.json is a pickle": _write("state.json", _pickle),
    "state.json has a new key": _state_edit(lambda s, m: s.update(payload=_b64(m))),
    "state.json has an unknown tree entry": _state_edit(lambda s, m: s["trees"].update(env={"~pickle": _b64(m)})),
    "optimizers.safetensors is a torch .pth": _write("optimizers.safetensors", _pth),
    "optimizers.safetensors has a pickle in its header": _tensors_metadata,
    "arrays.npz has an object array": _arrays_object,
    "arrays.npz is a pickle": _write("arrays.npz", _pickle),
    "arrays.npz has a pickled member": lambda ckpt, m: _npz_member_of(ckpt / "arrays.npz", m),
    "an extra file: rng.pkl": _write("rng.pkl", _pickle),
    "an old-style model.zip": _write("model.zip", lambda m: _legacy_bytes(m)),
    **{f"model/{k}": _in_checkpoint("model", v) for k, v in MODEL_PLANTS.items()},
}


def _npz_member_of(path: Path, marker: Path) -> None:
    with zipfile.ZipFile(path, "a") as z:
        z.writestr("payload.pkl", _pickle(marker))


def _legacy_bytes(marker: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("data", _pickle(marker))
        z.writestr("policy.pth", _pth(marker))
    return buf.getvalue()


def test_crafted_checkpoints_are_refused_by_train_resume(run_dir, tmp_path, marker, capsys):
    config, run = run_dir
    (ckpt_name,) = [p.name for p in (run / "checkpoints").iterdir()]
    checkpoint.read(run / "checkpoints" / ckpt_name)  # the intact one reads
    for name, plant in CHECKPOINT_PLANTS.items():
        copy = tmp_path / name.replace(" ", "_").replace("/", "_").replace(":", "").replace(".", "_")
        shutil.copytree(run, copy, ignore=shutil.ignore_patterns("tb"))
        plant(copy / "checkpoints" / ckpt_name, marker)
        with pytest.raises(ModelFileError):
            checkpoint.read(copy / "checkpoints" / ckpt_name)
        code, err = _cli(["train", "--algo", "ppo", "--config", config, "--out", copy, "--resume",
                          "--total-steps", "256"], capsys)
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, (name, err)
        assert not marker.exists(), name


# ---------------------------------------------------------------------------- SB3 zips of apc-bench 0.1

@pytest.fixture(scope="module")
def legacy(tmp_path_factory):
    """Genuine SB3 zips (``model.save``) of tiny PPO and SAC models on the benchmark env, each in a run
    folder with its config.yaml and vecnormalize.npz as apc-bench 0.1 saved them."""
    from agents import ppo, sac
    from agents.common import make_env
    from agents.normalization import save_vecnormalize
    from agents.runner import Run, normalize
    from agents.train import resolve_args

    tmp = tmp_path_factory.mktemp("legacy")
    torch.set_num_threads(1)  # the recorded actions and the converted network's are computed alike (test below)
    out = {}
    for algo, script in (("ppo", ppo), ("sac", sac)):
        args = resolve_args(algo, tiny_config(algo, tmp, scenario_overrides=QUICK, eval_overrides=QUICK))
        run = tmp / algo
        run.mkdir()
        env, _ = make_env(args)
        env = normalize(Run(algo, args, run), env)
        model = script.make_model(args, env, None)
        model.save(run / "model.zip")
        (run / "config.yaml").write_text((tmp / f"{algo}.yaml").read_text())
        save_vecnormalize(model.get_vec_normalize_env(), run / "vecnormalize.npz")
        obs = np.random.default_rng(0).normal(size=(5, *model.observation_space.shape)).astype(np.float32)
        out[algo] = (run, model.policy.state_dict(), obs, model.predict(obs, deterministic=True)[0])
    return out


def _crafted_zips(src: Path, dst: Path, marker: Path) -> dict[str, Path]:
    """Variants of ``src`` with a pickle in every place an SB3 zip can hold one."""
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    variants = {f"data[{k!r}]": ("data", {**data, k: {":type:": "<class 'object'>", ":serialized:": _b64(marker)}})
                for k in data}
    variants["data: a new key"] = ("data", {**data, "payload": {":serialized:": _b64(marker)}})
    variants["data is not JSON"] = ("data", _pickle(marker))
    for member in members:
        if member.endswith(".pth"):
            variants[member] = (member, _pth(marker))
    variants["an extra member"] = ("payload.pkl", _pickle(marker))
    out = {}
    for i, (name, (member, content)) in enumerate(variants.items()):
        path = dst / f"v{i}" / "model.zip"
        path.parent.mkdir(parents=True)
        with zipfile.ZipFile(path, "w") as z:
            for n, raw in {**members, member: content if isinstance(content, bytes) else json.dumps(content).encode()}.items():
                z.writestr(n, raw)
        for extra in ("config.yaml", "vecnormalize.npz"):
            shutil.copy(src.parent / extra, path.parent / extra)
        out[name] = path
    return out


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_crafted_sb3_zips_are_refused_everywhere(legacy, algo, run_dir, tmp_path, marker, capsys):
    run, _, _, _ = legacy[algo]
    config, trained = run_dir
    layout = gym.make(ENV_ID, scenario="test_ccl_agc").unwrapped.obs_layout
    zips = _crafted_zips(run / "model.zip", tmp_path, marker)
    assert len(zips) > 25 and {"policy.pth", "pytorch_variables.pth"} <= set(zips)
    (ckpt_name,) = [p.name for p in (trained / "checkpoints").iterdir()]
    for name, path in {"genuine": run / "model.zip", **zips}.items():
        for target in (path, path.parent):  # the zip, and its folder (a 0.1 run folder)
            with pytest.raises(ModelFileError, match="apc-bench convert-model"):
                load_policy(target, layout)
            with pytest.raises(ModelFileError):
                policy_info(target)
        for argv in (["evaluate", "--policy", path, "--scenario", "test_ccl_agc"],
                     ["leaderboard", "--agents", path, "--out", tmp_path / "lb"]):
            code, err = _cli(argv, capsys)
            assert code == 2 and "convert-model" in err and err.count("\n") == 1, (name, err)
        old_run = tmp_path / "old_run"  # a 0.1 run folder: its checkpoint holds the zip
        shutil.rmtree(old_run, ignore_errors=True)
        shutil.copytree(trained, old_run, ignore=shutil.ignore_patterns("tb"))
        old_ckpt = old_run / "checkpoints" / ckpt_name
        shutil.rmtree(old_ckpt)
        old_ckpt.mkdir()
        shutil.copy(path, old_ckpt / "model.zip")
        (old_ckpt / "state.json").write_text(json.dumps({"step": 128, "payload": _b64(marker)}))
        code, err = _cli(["train", "--algo", "ppo", "--config", config, "--out", old_run, "--resume"], capsys)
        assert code == 2 and "cannot be resumed" in err and err.count("\n") == 1, (name, err)
        # the explicit conversion command: reads data as JSON only and policy.pth with weights_only
        out = tmp_path / "converted" / name.replace("'", "").replace("[", "_").replace("]", "")
        code, err = _cli(["convert-model", path, "--out", out], capsys)
        assert code in (0, 2) and "Traceback" not in err, (name, err)
        if name in ("policy.pth", "data is not JSON", "data['observation_space']", "data['action_space']"):
            assert code == 2 and ("not converted" in err or "no readable shape" in err), (name, err)
        if name == "policy.pth":  # torch's refusal, without its advice on how to bypass the check
            refusal = err.split("error:", 1)[1]
            assert "Unsupported global" in refusal and "False" not in refusal and "safe_globals" not in refusal
        assert not marker.exists(), name
    assert not (tmp_path / "lb").exists()


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_convert_model_keeps_the_network_exactly(legacy, algo, tmp_path, capsys):
    run, state, obs, actions = legacy[algo]
    code, err = _cli(["convert-model", run / "model.zip", "--out", tmp_path / "model"], capsys)
    assert code == 0 and "restricted unpickler" in err and "only on files you trust" in err
    assert sorted(p.name for p in (tmp_path / "model").iterdir()) == [
        "config.yaml", "model.json", "policy.safetensors", "vecnormalize.npz"]
    saved = load_file(tmp_path / "model" / "policy.safetensors")
    assert saved.keys() == state.keys() and all(torch.equal(saved[k], state[k]) for k in state)
    from agents.loading import load_network

    _, network = load_network(tmp_path / "model")
    torch.set_num_threads(1)  # as the fixture: torch's kernels may round differently with another thread count
    np.testing.assert_array_equal(network.predict(obs, deterministic=True)[0], actions)
    code, err = _cli(["convert-model", run / "model.zip", "--out", tmp_path / "model"], capsys)
    assert code == 2 and "not an empty folder" in err  # never overwrites


def _unless_numba_cache(original, tripwire):
    """The tripwire, except for numba reading its on-disk cache of our own compiled kernels (not a model file)."""
    import sys as _sys

    def guard(*args, **kwargs):
        frame = _sys._getframe(1)
        while frame is not None:
            if frame.f_code.co_filename.endswith(os.path.join("numba", "core", "caching.py")):
                return original(*args, **kwargs)
            frame = frame.f_back
        return tripwire(*args, **kwargs)

    return guard


def test_no_loading_path_calls_an_unpickler(run_dir, tmp_path, monkeypatch, capsys):
    """With pickle's and torch's loaders and SB3's load replaced by tripwires, agents load, evaluate and resume."""
    import stable_baselines3.common.base_class as base_class
    import stable_baselines3.common.save_util as save_util

    from agents.train import train

    def tripwire(*args, **kwargs):
        raise AssertionError("an unpickler was called on a loading path")

    config, run = run_dir
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("tb"))
    for owner, name in ((pickle, "load"), (pickle, "loads"), (pickle, "Unpickler"), (torch, "load"),
                        (save_util, "json_to_data"), (save_util, "load_from_zip_file")):
        monkeypatch.setattr(owner, name, _unless_numba_cache(getattr(owner, name), tripwire))
    monkeypatch.setattr(base_class.BaseAlgorithm, "load", classmethod(tripwire))
    layout = gym.make(ENV_ID, scenario="test_ccl_agc").unwrapped.obs_layout
    model = SHIPPED if SHIPPED.is_dir() else copy / "model"  # a shipped model, or this run's
    assert load_policy(model, layout).predict(np.zeros((1, layout.size), np.float32))[0].shape == (1, 9)
    assert policy_info(model.parent)["n_turbines"] == 9
    code, err = _cli(["evaluate", "--policy", copy, "--scenario", "train_3x3_short", "--set", "episode_s=10",
                      "--set", "eval_start_s=2", "--set", "signal_start_s=2"], capsys)
    assert code == 0, err
    resumed = train("ppo", config, copy, total_steps=256, resume=True, progress=False)
    assert json.loads((resumed / "model.json").read_text())["num_timesteps"] == 256


# ============================================================================ hostile folders
# A folder from a stranger may declare any size, hold a FIFO or a link out, or carry values that would
# fail later: each family below is refused in one line (a ModelFileError naming the file and the member),
# quickly, before anything is allocated; the messages quote at most a short excerpt of what they read.

ARS = Path(__file__).resolve().parent.parent / "models" / "ars_residual_teq_ccl_ff" / "seed1" / "model"
PPO_MA = Path(__file__).resolve().parent.parent / "models" / "ppo_ma_residual_teq_ccl" / "seed1" / "model"
MAX_MESSAGE = 400
"""The longest refusal a user sees (paths included): a short excerpt of what was read, never the value."""


@contextlib.contextmanager
def _deadline(seconds: float):
    """Fail (instead of hanging) if the block runs longer than ``seconds`` (a FIFO that blocks, a huge parse)."""
    def expired(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _copy(tmp_path: Path, source: Path = ARS, name: str = "m") -> Path:
    folder = tmp_path / name
    shutil.copytree(source, folder)
    return folder


def _refused(folder: Path, *fragments: str) -> str:
    """The one-line ModelFileError of loading ``folder`` (within 5 s), which must contain every fragment."""
    layout = _layout()
    with _deadline(5.0), pytest.raises(ModelFileError) as refused:
        load_policy(folder, layout)
    message = str(refused.value)
    assert "\n" not in message and len(message) <= MAX_MESSAGE, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    return message


_LAYOUT = []


def _layout():
    """The env's observation layout, after loading the shipped folders once: the 5 s bound is on loading a
    folder, not on importing torch and SB3 (several seconds on a busy machine)."""
    if not _LAYOUT:
        _LAYOUT.append(gym.make(ENV_ID, scenario="test_ccl_agc").unwrapped.obs_layout)
        for folder in (ARS, PPO_MA, SHIPPED):
            load_policy(folder, _LAYOUT[0])
    return _LAYOUT[0]


def _edit_json(folder: Path, name: str, **changes) -> None:
    data = json.loads((folder / name).read_text())
    data.update(changes)
    (folder / name).write_text(json.dumps(data))


def _edit_config(folder: Path, old: str, new: str) -> None:
    text = (folder / "config.yaml").read_text()
    assert old in text, old
    (folder / "config.yaml").write_text(text.replace(old, new))


def _stats(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / "vecnormalize.npz", allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def _npy_bytes(shape, dtype="<f8", data: bytes = b"") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue() + data


def _safetensors_bytes(header: dict, data: bytes) -> bytes:
    raw = json.dumps(header).encode()
    return len(raw).to_bytes(8, "little") + raw + data


def test_declared_sizes_are_checked_before_anything_is_allocated(tmp_path):
    """Spaces, layers, the parameter count, safetensors and .npz headers, file sizes: refused, none believed."""
    cases = {
        "observation 100,000 x 100,000": (lambda f: _edit_json(f, "model.json", observation_shape=[100000, 100000]),
                                          ("model.json", "observation_shape", "10,000,000,000 elements", "65,536")),
        "action 10^9": (lambda f: _edit_json(f, "model.json", action_shape=[10**9]), ("action_shape", "1,024")),
        "net_arch 10^8": (lambda f: _edit_config(f, "net_arch: [16]", "net_arch: [100000000]"),
                          ("config.yaml", "net_arch", "4,096 units")),
        "net_arch [10^6, 10^6]": (lambda f: _edit_config(f, "net_arch: [16]", "net_arch: [1000000, 1000000]"),
                                  ("net_arch", "4,096 units")),
        "4M parameters": (lambda f: _edit_config(f, "net_arch: [16]", "net_arch: [4096, 4096]"),
                          ("config.yaml", "16,916,481 parameters", "at most 4,000,000")),
        "a sparse 12 GB safetensors": (lambda f: os.truncate(f / "policy.safetensors", 12 << 30),
                                       ("policy.safetensors", "12,884,901,888 bytes", "67,108,864 allowed")),
        "a 40 GB tensor declared in a small file": (
            lambda f: (f / "policy.safetensors").write_bytes(_safetensors_bytes(
                {"w": {"dtype": "F32", "shape": [100000, 100000], "data_offsets": [0, 40_000_000_000]}}, b"\0" * 64)),
            ("policy.safetensors", "tensor 'w'", "40,000,000,000 bytes")),
        "a header length of 2^60": (lambda f: (f / "policy.safetensors").write_bytes((1 << 60).to_bytes(8, "little") + b"{}"),
                                    ("policy.safetensors", "1,152,921,504,606,846,976 bytes, more than")),
        "a header longer than the file": (lambda f: (f / "policy.safetensors").write_bytes((100).to_bytes(8, "little") + b"{}"),
                                          ("policy.safetensors", "declares 100 bytes, the file has only 2")),
        ".npz member declaring 1.5e9 floats": (lambda f: _npz_with(f, obs_mean=_npy_bytes((1_500_000_000,), data=b"\0" * 248)),
                                               ("vecnormalize.npz", "member 'obs_mean.npy'", "12,000,000,000 bytes")),
        ".npz member of 100 MB uncompressed (a deflate bomb)": (
            lambda f: _npz_with(f, obs_mean=_npy_bytes((12_500_000,), data=bytes(100_000_000))),
            ("vecnormalize.npz", "16,777,216 bytes uncompressed")),
        "a 200 MB config.yaml": (lambda f: os.truncate(f / "config.yaml", 200 << 20), ("config.yaml", "1,048,576 allowed")),
        "config nested 10,000 deep": (lambda f: _edit_config(f, "net_arch: [16]", "net_arch: " + "[" * 10000 + "]" * 10000),
                                      ("config.yaml", "nested")),
        "a 5,000-digit integer in config.yaml": (lambda f: _edit_config(f, "seed: 1\n", "seed: " + "9" * 5000 + "\n"),
                                                 ("config.yaml", "cannot be read")),
        "model.json nested 100,000 deep": (lambda f: (f / "model.json").write_text("[" * 100000 + "]" * 100000),
                                           ("model.json", "nested")),
        "a 5,000-digit num_timesteps": (lambda f: (f / "model.json").write_text(
            (f / "model.json").read_text().replace('"num_timesteps": 16640000', '"num_timesteps": ' + "9" * 5000)),
            ("model.json", "4300 digits")),
    }
    for name, (craft, fragments) in cases.items():
        folder = _copy(tmp_path, name=name.replace(" ", "_").replace("/", "_"))
        craft(folder)
        t0 = time.perf_counter()
        _refused(folder, *fragments)
        assert time.perf_counter() - t0 < 5.0, name


def _npz_with(folder: Path, **members: bytes) -> None:
    """Rewrite vecnormalize.npz with some members' raw .npy bytes replaced (deflated)."""
    stats = _stats(folder)
    with zipfile.ZipFile(folder / "vecnormalize.npz", "w", zipfile.ZIP_DEFLATED) as z:
        for key, value in stats.items():
            if key in members:
                z.writestr(f"{key}.npy", members[key])
            else:
                buf = io.BytesIO()
                np.lib.format.write_array(buf, value)
                z.writestr(f"{key}.npy", buf.getvalue())


def test_only_regular_files_inside_the_folder_are_read(tmp_path):
    """FIFOs (directly or through a link), devices, folders and links out of the folder are refused at once."""
    outside = tmp_path / "outside"
    outside.mkdir()
    os.mkfifo(outside / "fifo")
    shutil.copy(ARS / "policy.safetensors", outside / "policy.safetensors")

    def fifo(name):
        def craft(f):
            (f / name).unlink()
            os.mkfifo(f / name)
        return craft

    def link(name, target):
        def craft(f):
            (f / name).unlink()
            (f / name).symlink_to(target)
        return craft

    def folder_instead(f):
        (f / "policy.safetensors").unlink()
        (f / "policy.safetensors").mkdir()

    cases = {
        "FIFO policy.safetensors": (fifo("policy.safetensors"), ("policy.safetensors", "not a regular file (a FIFO)")),
        "FIFO vecnormalize.npz": (fifo("vecnormalize.npz"), ("vecnormalize.npz", "a FIFO")),
        "FIFO config.yaml": (fifo("config.yaml"), ("config.yaml", "a FIFO")),
        "FIFO model.json": (fifo("model.json"), ("model.json", "a FIFO")),
        "a link to a FIFO inside": (lambda f: (fifo("policy.safetensors")(f), link("vecnormalize.npz", "policy.safetensors")(f)),
                                    ("not a regular file (a FIFO)",)),
        "a link to a FIFO outside": (link("policy.safetensors", outside / "fifo"), ("leaves its folder",)),
        "a link to a valid file outside": (link("policy.safetensors", outside / "policy.safetensors"),
                                           ("policy.safetensors", "leaves its folder")),
        "a link to /dev/zero": (link("vecnormalize.npz", "/dev/zero"), ("vecnormalize.npz", "leaves its folder")),
        "a link through ..": (link("config.yaml", "../m/../outside/policy.safetensors"), ("config.yaml", "leaves its folder")),
        "a link loop": (link("config.yaml", "config.yaml"), ("config.yaml", "cannot be resolved")),
        "a folder as policy.safetensors": (folder_instead, ("policy.safetensors", "not a regular file (a folder)")),
    }
    for name, (craft, fragments) in cases.items():
        shutil.rmtree(tmp_path / "m", ignore_errors=True)
        folder = _copy(tmp_path)
        craft(folder)
        _refused(folder, *fragments)
    run = tmp_path / "run"  # a run folder whose model/ is a link out of it
    run.mkdir()
    (run / "model").symlink_to(_copy(tmp_path, name="elsewhere"))
    _refused(run, "leaves its folder")


def test_values_are_checked_at_load(tmp_path):
    """Non-finite weights and statistics, negative variances, shapes that disagree with model.json or the
    network, settings that disagree with config.yaml, a .npy for an .npz, format_version: true."""
    def tensors(fn):
        def craft(f):
            t = load_file(f / "policy.safetensors")
            fn(t)
            save_file(t, str(f / "policy.safetensors"))
        return craft

    def stats(**changes):
        def craft(f):
            s = _stats(f)
            s.update({k: (v(s) if callable(v) else v) for k, v in changes.items()})
            np.savez(f / "vecnormalize.npz", **s)
        return craft

    first = "layers.0.weight"
    cases = {
        "a NaN weight": (tensors(lambda t: t[first].view(-1).__setitem__(0, float("nan"))),
                         ("policy.safetensors", f"tensor '{first}'", "NaN or infinite")),
        "an infinite weight": (tensors(lambda t: t[first].view(-1).__setitem__(3, float("inf"))), ("NaN or infinite",)),
        "a tensor of another shape": (tensors(lambda t: t.update({first: torch.zeros(16, 30)})),
                                      (f"tensor '{first}' is float32 (16, 30)", "(16, 31)")),
        "a float64 tensor": (tensors(lambda t: t.update({first: t[first].double()})), ("float64", "float32")),
        "a NaN variance": (stats(obs_var=lambda s: np.where(np.arange(31) == 2, np.nan, s["obs_var"])),
                           ("vecnormalize.npz", "member 'obs_var.npy'", "NaN or infinite")),
        "a negative variance": (stats(obs_var=lambda s: -s["obs_var"]), ("member 'obs_var'", "negative")),
        "an infinite mean": (stats(obs_mean=lambda s: s["obs_mean"] + np.inf), ("obs_mean", "NaN or infinite")),
        "statistics of 30 features": (stats(obs_mean=lambda s: s["obs_mean"][:30]),
                                      ("member 'obs_mean'", "shape (30,)", "observation_shape is (31,)")),
        "a float32 variance": (stats(obs_var=lambda s: s["obs_var"].astype(np.float32)), ("obs_var", "float32")),
        "a mean of 1e300": (stats(obs_mean=lambda s: s["obs_mean"] + 1e300), ("member 'obs_mean'", "beyond 1e+12")),
        "an observation shape the config does not make": (
            lambda f: _edit_json(f, "model.json", observation_shape=[32]),
            ("model.json", "observation_shape [32]", "obs_features relative and frame_stack 1 make 31 network inputs")),
        "norm_obs: false against the config's true": (stats(norm_obs=np.bool_(False)),
                                                      ("member 'norm_obs'", "config.yaml says norm_obs: true")),
        "another clip_obs": (stats(clip_obs=np.float64(5.0)), ("member 'clip_obs'", "clip_obs: 10.0")),
        "a .npy for the .npz": (lambda f: np.save(open(f / "vecnormalize.npz", "wb"), np.zeros(31)),
                                ("vecnormalize.npz", "a .npy file where an .npz archive")),
        "format_version: true": (lambda f: _edit_json(f, "model.json", format_version=True),
                                 ("model.json", "version True")),
        "NaN in model.json": (lambda f: (f / "model.json").write_text(
            (f / "model.json").read_text().replace("16640000", "NaN")), ("model.json", "NaN")),
        "a NaN clip_obs in config.yaml": (lambda f: _edit_config(f, "clip_obs: 10.0", "clip_obs: .nan"),
                                          ("config.yaml", "clip_obs", "finite")),
    }
    for name, (craft, fragments) in cases.items():
        shutil.rmtree(tmp_path / "m", ignore_errors=True)
        folder = _copy(tmp_path)
        craft(folder)
        _refused(folder, *fragments)


def test_messages_quote_only_a_short_excerpt(tmp_path, capsys):
    """Nested aliases are never expanded into a message; a 10,000-key safetensors metadata, a 1 MB scenario
    name or a huge value are cut; every CLI refusal is one line with exit code 2."""
    folder = _copy(tmp_path, name="aliases")  # 140 bytes of YAML that expand to 31,250 list items (under the node limit)
    nested = "&a0 [x, x, x, x, x, x, x, x, x, x]"
    for i in range(1, 6):
        nested = f"&a{i} [{nested}, {', '.join([f'*a{i - 1}'] * 4)}]"
    _edit_config(folder, "net_arch: [16]", f"net_arch: {nested}")
    _refused(folder, "config.yaml", "net_arch")
    bigger = _copy(tmp_path, name="bomb")  # nested aliases past strict YAML's 100,000-node limit
    (bigger / "config.yaml").write_text("a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 9)) + "b: *a8\n")
    _refused(bigger, "config.yaml", "expands to more than 100,000 values")
    long_name = _copy(tmp_path, name="long")
    _edit_json(long_name, "model.json", format="x" * 1_000_000)
    assert len(_refused(long_name, "model.json")) < MAX_MESSAGE
    meta = _copy(tmp_path, name="meta")
    save_file(load_file(meta / "policy.safetensors"), str(meta / "policy.safetensors"),
              metadata={f"k{i}" * 50: "v" * 1000 for i in range(500)})
    _refused(meta, "policy.safetensors", "unexpected metadata")
    save_file(load_file(meta / "policy.safetensors"), str(meta / "policy.safetensors"),
              metadata={f"k{i}" * 50: "v" * 1000 for i in range(10_000)})
    _refused(meta, "policy.safetensors", "header declares 12,504,808 bytes, more than the 1,048,576 allowed")
    for crafted in (folder, bigger, long_name, meta):
        code, err = _cli(["evaluate", "--policy", crafted, "--scenario", "test_ccl_agc"], capsys)
        assert code == 2 and err.count("\n") == 1 and len(err) < MAX_MESSAGE + 50 and "Traceback" not in err, err


def _opened_while_loading(folder: Path) -> list[str]:
    """The files a fresh Python process opens while it loads ``folder`` (an audit hook, after the imports)."""
    script = textwrap.dedent(f"""
        import os, sys
        import gymnasium as gym
        from agents.loading import load_policy, policy_info
        from apc_env.evaluation import ENV_ID
        layout = gym.make(ENV_ID, scenario="test_ccl_agc").unwrapped.obs_layout
        opened = []
        sys.addaudithook(lambda event, args: opened.append(os.fsdecode(args[0]))
                         if event == "open" and isinstance(args[0], (str, bytes, os.PathLike)) else None)
        load_policy({str(folder)!r}, layout)
        policy_info({str(folder)!r})
        print("\\n".join(opened))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


def test_loading_reads_nothing_outside_the_folder(tmp_path):
    """A ppo-ma model's config names its training scenarios; loading it opens none of them (it used to load
    each, so that a scenario path of /etc/passwd put that file into the error, and /dev/zero exhausted memory)."""
    folder = _copy(tmp_path, PPO_MA)
    secret = tmp_path / "secret.yaml"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    os.mkfifo(tmp_path / "fifo.yaml")
    _edit_config(folder, "scenario: [train_3x3_short, train_field]",
                 f"scenario: [{secret}, /dev/zero, {tmp_path / 'fifo.yaml'}, /etc/passwd]")
    _edit_config(folder, "num_envs: 16", "num_envs: 16")
    with _deadline(20.0):
        policy = load_policy(folder, _layout())
    assert np.isfinite(policy.predict(np.zeros((1, _layout().size), np.float32))[0]).all()
    assert [p for p in _opened_while_loading(folder) if not _code_or_inside(p, folder)] == []


def _code_or_inside(path: str, folder: Path) -> bool:
    """A file of ``folder``, or code: the interpreter's and its packages', our packages' modules and caches,
    package metadata. (Data such as configs/scenarios/*.yaml, /etc/passwd or a FIFO are neither.)"""
    repo = Path(agents_pkg.__file__).resolve().parent.parent
    ours = tuple(str(repo / name) + os.sep for name in ("agents", "apc_env", "baselines"))
    code = Path(path).suffix in (".py", ".pyc", ".so", ".sources", ".nbi", ".nbc") or path.endswith("__pycache__")
    return (Path(path).resolve().is_relative_to(folder.resolve()) or path.startswith((sys.prefix, sys.base_prefix))
            or (path.startswith(ours) and code) or "egg-info" in path or path.startswith("__editable__"))


def test_training_still_checks_its_scenarios(tmp_path):
    """The checks that need scenario files moved from validate() to check_scenarios(), which training runs."""
    from agents.train import resolve_args

    config = tiny_config("ppo-ma", tmp_path, batch_size=100)
    with pytest.raises(ValueError, match="batch_size: must divide the rollout size n_steps \\* env slots = 576"):
        resolve_args("ppo-ma", config)
    bad = tiny_config("ppo-ma", tmp_path, name="devzero", scenario="/dev/zero")
    with _deadline(10.0), pytest.raises(ValueError) as refused:
        resolve_args("ppo-ma", bad)
    assert "/dev/zero" in str(refused.value) and "\n" not in str(refused.value)


@pytest.mark.parametrize("algo", ["ppo", "sac", "rppo", "ppo-ma", "ars", "rllib-ppo-ma"])
def test_parameter_count_is_the_built_networks(algo):
    """Each script's parameter_count (checked against MAX_PARAMETERS before a network is built) is exact."""
    from gymnasium import spaces

    from agents.algos import ALGORITHMS, script
    from agents.config import agents_config_dir, load_agent_config

    _, args = load_agent_config(agents_config_dir() / ALGORITHMS[algo].config)
    module = script(algo)
    for net_arch, obs, act in (([], 7, 1), ([5, 3], 11, 4), ([16], 31, 9)):
        args.net_arch = net_arch
        if algo == "rllib-ppo-ma":
            args.policies = "per_turbine" if act > 1 else "shared"
        network = module.build_network(args, spaces.Box(-np.inf, np.inf, (obs,), np.float32),
                                       spaces.Box(-1.0, 1.0, (act,), np.float32))
        built = sum(t.numel() for t in network.state_dict().values())
        assert module.parameter_count(args, (obs,), (act,)) == built, (algo, net_arch)


def _arrays_edit(fn):
    def craft(ckpt: Path) -> None:
        with np.load(ckpt / "arrays.npz", allow_pickle=False) as d:
            arrays = {k: d[k] for k in d.files}
        fn(arrays)
        np.savez(ckpt / "arrays.npz", **arrays)
    return craft


def _tensors_edit(fn):
    def craft(ckpt: Path) -> None:
        t = load_file(ckpt / "optimizers.safetensors")
        fn(t)
        save_file(t, str(ckpt / "optimizers.safetensors"))
    return craft


def _group_edit(**changes):
    def craft(ckpt: Path) -> None:
        state = json.loads((ckpt / "state.json").read_text())
        state["torch"]["optimizers"]["policy.optimizer"]["param_groups"][0].update(changes)
        (ckpt / "state.json").write_text(json.dumps(state))
    return craft


def _fifo_for(name: str):
    def craft(ckpt: Path) -> None:
        (ckpt / name).unlink()
        os.mkfifo(ckpt / name)
    return craft


def _python_rng(ckpt: Path) -> None:
    state = json.loads((ckpt / "state.json").read_text())
    state["trees"]["rng"]["~dict"]["python"]["~tuple"][1]["~tuple"] = [1, 2, 3]
    (ckpt / "state.json").write_text(json.dumps(state))


def test_checkpoints_are_validated_whole_before_a_resume_works(run_dir, tmp_path, capsys):
    """A corrupt checkpoint is refused in one line by ``train --resume`` (exit code 2) before "resuming ..." is
    printed or anything trains: its settings (a learning rate of "abc", 1e30, NaN), its tensors and arrays
    (NaN, the wrong shape), its generators, truncated or FIFO files."""
    config, run = run_dir
    (ckpt_name,) = [p.name for p in (run / "checkpoints").iterdir()]
    exp_avg = "policy.optimizer/state/0/exp_avg"
    cases = {
        "a learning rate of 'abc'": (_group_edit(lr="abc"), "lr is 'abc', expected a number in (0, 1]"),
        "a learning rate of 1e30": (_group_edit(lr=1e30), "lr is 1e+30"),
        "a negative learning rate": (_group_edit(lr=-0.1), "lr is -0.1"),
        "a NaN learning rate": (lambda c: (c / "state.json").write_text(
            (c / "state.json").read_text().replace('"lr": 0.0003', '"lr": NaN')), "NaN is not a number the format holds"),
        "betas of three": (_group_edit(betas=[0.9, 0.99, 0.5]), "betas is"),
        "an Adam moment of another shape": (_tensors_edit(lambda t: t.update({exp_avg: torch.zeros(3)})),
                                            "state 'exp_avg' of parameter 0"),
        "a NaN Adam moment": (_tensors_edit(lambda t: t[exp_avg].view(-1).__setitem__(0, float("nan"))),
                              f"tensor '{exp_avg}': holds NaN or infinite values"),
        "a torch generator of 10 bytes": (_tensors_edit(lambda t: t.update({"rng/torch": torch.zeros(10, dtype=torch.uint8)})),
                                          "tensor 'rng/torch' is not a torch generator state"),
        "a broken Python generator": (_python_rng, "a saved generator is not valid"),
        "NaN last observations": (_arrays_edit(lambda a: a["model._last_obs"].__setitem__((0, 0), np.nan)),
                                  "member 'model._last_obs': holds NaN or infinite values"),
        "last observations of another width": (_arrays_edit(lambda a: a.update({"model._last_obs": a["model._last_obs"][:, :5]})),
                                               "member 'model._last_obs': shape (2, 5)"),
        "last observations of three envs": (_arrays_edit(lambda a: a.update({"model._last_obs": np.concatenate(
            [a["model._last_obs"], a["model._last_obs"][:1]])})), "model._last_obs is float32 (3,"),
        "a truncated arrays.npz": (lambda c: os.truncate(c / "arrays.npz", 1000), "arrays.npz: not a readable .npz archive"),
        "a FIFO arrays.npz": (_fifo_for("arrays.npz"), "arrays.npz': not a regular file (a FIFO)"),
        "a FIFO optimizers.safetensors": (_fifo_for("optimizers.safetensors"), "not a regular file (a FIFO)"),
        "a FIFO state.json": (_fifo_for("state.json"), "not a regular file (a FIFO)"),
        "a NaN weight in its model": (lambda c: _nan_weight(c / "model"), "holds NaN or infinite values"),
    }
    for name, (craft, fragment) in cases.items():
        copy = tmp_path / name.replace(" ", "_").replace("'", "")
        shutil.copytree(run, copy, ignore=shutil.ignore_patterns("tb"))
        craft(copy / "checkpoints" / ckpt_name)
        with _deadline(60.0):
            code = main([str(a) for a in ["train", "--algo", "ppo", "--config", config, "--out", copy, "--resume",
                                          "--total-steps", "256"]])
        out, err = capsys.readouterr()
        assert code == 2 and err.count("\n") == 1 and fragment in err and len(err) < MAX_MESSAGE + 50, (name, err)
        assert "resuming" not in out and "Traceback" not in err, (name, out)
        assert not (copy / "checkpoints" / "step_000000256").exists(), name


def _nan_weight(model: Path) -> None:
    t = load_file(model / "policy.safetensors")
    first = sorted(t)[0]
    t[first].view(-1)[0] = float("nan")
    save_file(t, str(model / "policy.safetensors"))
