"""The saved-model format: a folder of tensors, arrays and a strict config; nothing in it is unpickled.

::

    model/
      model.json          format and version, algorithm, the spaces' shapes, what wrote it
      config.yaml         the run's resolved config (strict YAML, agents.config)
      policy.safetensors  the policy network's state_dict (safetensors: a JSON header and raw tensors)
      vecnormalize.npz    normalisation statistics, plain arrays (only when the run normalises)

To load, the network is rebuilt from ``config.yaml`` by the algorithm's script
(:mod:`agents.algos`) and the tensors are loaded into it (:mod:`agents.loading`); SB3's
``load`` is never called. :func:`read_model` refuses, with a one-line
:class:`~agents.safefiles.ModelFileError` naming the file, anything the format does not
hold: a missing or an extra file, a file that is not a regular file inside the folder (a
FIFO, a device, a link out of it), an unknown key, a YAML tag, a pickled array, safetensors
metadata, a size beyond :mod:`agents.limits` (the spaces, the layers, the network's
parameter count, every file), ``model.json`` and ``config.yaml`` that disagree. The tensors
(:func:`read_policy_tensors`) must then be exactly the rebuilt network's, in name, dtype and
shape (checked on the safetensors header, before the data are read) and finite; the
statistics (:func:`agents.normalization.read_stats`) finite, of the observation's shape,
their settings the config's. Loading reads nothing outside the folder: not even the
training scenarios its config names. SB3 zips of earlier versions are converted once by ``apc-bench convert-model``
(:mod:`agents.convert`), which says that it unpickles.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from apc_env.safeio import UnsafeFileError, check_path_text, excerpt, open_regular

from . import limits
from .algos import script
from .config import read_run_config, save_config
from .normalization import FILE_NAME as NORM_FILE
from .normalization import save_vecnormalize
from .safefiles import (ModelFileError, check_entries, check_finite, entries, member, quoted, read_json, read_tensors,
                        write_json, write_tensors)

FORMAT = "apc-bench model"
FORMAT_VERSION = 1
META_FILE = "model.json"
CONFIG_FILE = "config.yaml"
POLICY_FILE = "policy.safetensors"
MODEL_DIR = "model"
"""The model folder's name inside a run folder."""
META_KEYS = ("format", "format_version", "algo", "observation_shape", "action_shape", "action_bounds",
             "num_timesteps", "written_by")
ACTION_BOUNDS = [-1.0, 1.0]
"""Every apc-bench agent acts in Box(-1, 1) (a normalised demand or a bounded correction)."""
_ZIP_MAGIC = b"PK\x03\x04"


@dataclass(frozen=True)
class ModelFolder:
    """A checked model folder: what it is, without its tensors."""

    path: Path
    algo: str
    args: Any
    observation_shape: tuple[int, ...]
    action_shape: tuple[int, ...]
    num_timesteps: int

    @property
    def policy_file(self) -> Path:
        return self.path / POLICY_FILE

    @property
    def norm_file(self) -> Path | None:
        return self.path / NORM_FILE if normalises(self.args) else None


def normalises(args: Any) -> bool:
    """Whether a run keeps normalisation statistics (and its model a ``vecnormalize.npz``)."""
    return bool(args.norm_obs or args.norm_reward)


def expected_files(args: Any) -> set[str]:
    """The files of a model folder of a run with these ``args``."""
    return {META_FILE, CONFIG_FILE, POLICY_FILE} | ({NORM_FILE} if normalises(args) else set())


def _head(path: Path, size: int) -> bytes:
    """The first ``size`` bytes of a regular file (b"" for anything else: a FIFO is not waited for)."""
    try:
        with open_regular(path, 1 << 62, "file") as f:
            return f.read(size)
    except (UnsafeFileError, OSError):
        return b""


def is_legacy_zip(path: Path) -> bool:
    """True for a zip file (an SB3 model zip of apc-bench 0.1), judged by its first bytes only."""
    return _head(path, 4) == _ZIP_MAGIC


def legacy_message(path: Path) -> str:
    """The one-line refusal of an SB3 zip, with the way out."""
    return (f"{path}: an SB3 model zip (apc-bench 0.1 format), which can carry pickled code and is not loaded; "
            f"if you trust it, convert it once: apc-bench convert-model {path} --out DIR")


def model_dir(path: str | Path) -> Path:
    """The model folder of ``path``: a model folder itself, or a run folder holding ``model/`` (not a link out)."""
    path = Path(path)
    try:
        check_path_text(str(path), "model folder")
    except UnsafeFileError as err:
        raise ModelFileError(str(err)) from None
    if path.is_file():
        if is_legacy_zip(path):
            raise ModelFileError(legacy_message(path))
        raise ModelFileError(f"{path}: not a model folder (a saved agent is a folder with {META_FILE}, "
                             f"{CONFIG_FILE} and {POLICY_FILE})")
    if not path.is_dir():
        kind = "no such model folder" if not path.exists() else "not a model folder (not a folder at all)"
        raise ModelFileError(f"{path}: {kind}")
    has_meta = (path / META_FILE).exists() or (path / META_FILE).is_symlink()
    if (path / MODEL_DIR).is_dir() and not has_meta:
        member(path, MODEL_DIR)  # a run folder's model/ may not be a link out of it
        return path / MODEL_DIR
    names = entries(path)
    zips = sorted(path / n for n in names if n.endswith(".zip") and is_legacy_zip(member(path, n)))
    if zips and not has_meta:
        raise ModelFileError(legacy_message(zips[0]))
    if (path / "checkpoints").is_dir() and not has_meta:
        raise ModelFileError(f"{path}: a run folder without its final model (training has not finished); "
                             f"a checkpoint's model is {path / 'checkpoints' / 'step_*' / MODEL_DIR}")
    return path


def read_model(path: str | Path) -> ModelFolder:
    """Check a model folder (see the module docstring) and read its metadata and config; nothing is built yet.

    Every file is a regular file inside the folder; ``model.json`` and ``config.yaml`` must
    agree and their sizes be within :mod:`agents.limits`, including the parameter count of
    the network the config describes (so that building it allocates a bounded amount).
    """
    folder = model_dir(path)
    names = entries(folder)
    for name in (META_FILE, CONFIG_FILE):
        if name not in names:
            hint = " (the run's config.yaml must be saved with the model)" if name == CONFIG_FILE else ""
            raise ModelFileError(f"{folder}: not a model folder: {name} is missing{hint}")
    where = folder / META_FILE
    meta = read_json(member(folder, META_FILE), META_KEYS)
    fmt, version = meta["format"], meta["format_version"]
    if fmt != FORMAT or type(version) is not int or version != FORMAT_VERSION:
        raise ModelFileError(f"{where}: format {quoted(fmt)} version {excerpt(version, 20)}; "
                             f"this apc-bench reads {FORMAT!r} version {FORMAT_VERSION}")
    member(folder, CONFIG_FILE)
    try:
        algo, args = read_run_config(folder)
    except ModelFileError:
        raise
    except ValueError as err:
        raise ModelFileError(str(err)) from None
    if meta["algo"] != algo:
        raise ModelFileError(f"{where}: algo {quoted(meta['algo'])}, but {folder / CONFIG_FILE} is for {algo!r}")
    obs_shape = _shape(where, "observation_shape", meta["observation_shape"], limits.MAX_OBSERVATION_SIZE)
    act_shape = _shape(where, "action_shape", meta["action_shape"], limits.MAX_ACTION_SIZE)
    if meta["action_bounds"] != ACTION_BOUNDS:
        raise ModelFileError(f"{where}: action_bounds must be {ACTION_BOUNDS}, got {excerpt(meta['action_bounds'], 40)}")
    steps = meta["num_timesteps"]
    if type(steps) is not int or not 0 <= steps <= limits.MAX_TIMESTEPS:
        raise ModelFileError(f"{where}: num_timesteps must be an integer in 0..{limits.MAX_TIMESTEPS:.0e}, "
                             f"got {excerpt(steps, 30)}")
    written = meta["written_by"]
    if (not isinstance(written, dict) or len(written) > 16
            or not all(isinstance(k, str) and isinstance(v, str) and len(k) + len(v) < 200 for k, v in written.items())):
        raise ModelFileError(f"{where}: written_by must map a few names to version strings")
    inputs = network_inputs(algo, args, act_shape)
    if math.prod(obs_shape) != inputs:
        raise ModelFileError(f"{where}: observation_shape {list(obs_shape)}, but {CONFIG_FILE}'s obs_features "
                             f"{args.obs_features} and frame_stack {args.frame_stack} make {inputs} network inputs")
    check_entries(folder, names, expected_files(args), "file")
    for name in expected_files(args):
        member(folder, name)
    count = script(algo).parameter_count(args, obs_shape, act_shape)
    if count > limits.MAX_PARAMETERS:
        raise ModelFileError(f"{folder / CONFIG_FILE}: net_arch {excerpt(args.net_arch, 40)} on model.json's "
                             f"observation_shape {excerpt(list(obs_shape), 30)} makes a network of {count:,} "
                             f"parameters (at most {limits.MAX_PARAMETERS:,})")
    return ModelFolder(folder, algo, args, obs_shape, act_shape, steps)


def network_inputs(algo: str, args: Any, action_shape: tuple[int, ...]) -> int:
    """The network inputs a config describes on the env its agents train on: one turbine's local features
    for a shared network, the farm's for a single-agent one (of ``action_shape[0]`` turbines), times
    ``frame_stack``."""
    from apc_env.envs.observation import ObservationLayout
    from apc_env.registration import env_version

    from .algos import algorithm
    from .config import ENV_ID
    from .features import global_size, local_feature_size

    version = env_version(ENV_ID)
    if algorithm(algo).shared:
        per_frame = local_feature_size(ObservationLayout(1, version=version), args.obs_features)
    else:
        per_frame = global_size(ObservationLayout(action_shape[0], version=version), args.obs_features)
    return per_frame * args.frame_stack


def tensor_specs(module: Any) -> dict[str, tuple[str, tuple[int, ...]]]:
    """``{name: (torch dtype name, shape)}`` of a torch module's state_dict: what its saved tensors must be."""
    return {name: (str(value.dtype).removeprefix("torch."), tuple(value.shape))
            for name, value in module.state_dict().items()}


def read_policy_tensors(folder: ModelFolder, network: Any) -> dict[str, Any]:
    """The tensors of ``policy.safetensors``, checked against ``network`` (built from the config) before
    they are read: exactly its names, dtypes and shapes, finite."""
    return read_tensors(member(folder.path, POLICY_FILE), max_bytes=limits.MAX_POLICY_BYTES,
                        expected=tensor_specs(network))


def load_tensors_into(module: Any, tensors: dict[str, Any], where: Path) -> None:
    """Load ``tensors`` into a torch module, refusing any missing, extra, misshapen or non-finite one (ModelFileError)."""
    expected = tensor_specs(module)
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        what = f"lacks {quoted(missing[0])}" if missing else f"has the unexpected tensor {quoted(extra[0])}"
        raise ModelFileError(f"{where}: {what}: it does not fit the network its config describes")
    for name, value in tensors.items():
        dtype, shape = str(value.dtype).removeprefix("torch."), tuple(value.shape)
        if (dtype, shape) != expected[name]:
            raise ModelFileError(f"{where}: tensor {quoted(name)} is {dtype} {excerpt(shape, 60)}, the network's "
                                 f"{expected[name][0]} {expected[name][1]}")
        check_finite(value, f"{where}: tensor {quoted(name)}")
    module.load_state_dict(tensors, strict=True)


def _shape(where: Path, key: str, value: Any, most: int) -> tuple[int, ...]:
    ok = (isinstance(value, list) and 0 < len(value) <= limits.MAX_SHAPE_DIMS
          and all(type(v) is int and v > 0 for v in value))
    if not ok:
        raise ModelFileError(f"{where}: {key} must be a list of 1 to {limits.MAX_SHAPE_DIMS} positive integers, "
                             f"got {excerpt(value, 40)}")
    if math.prod(value) > most:
        raise ModelFileError(f"{where}: {key} {excerpt(value, 40)} has {math.prod(value):,} elements "
                             f"(at most {most:,})")
    return tuple(value)


def versions() -> dict[str, str]:
    """The versions of what writes a model (informational: never interpreted on load)."""
    import stable_baselines3
    import torch

    from apc_env import __version__

    return {"apc_env": __version__, "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}


def save_model(path: str | Path, algo: str, args: Any, network: Any, observation_shape: tuple[int, ...],
               action_shape: tuple[int, ...], vecnormalize: Any = None, num_timesteps: int = 0) -> Path:
    """Write a model folder at ``path`` (replacing one there): the network's tensors, the config, the statistics.

    ``vecnormalize`` (an SB3 ``VecNormalize``, or its statistics as :func:`save_vecnormalize`
    takes them) is required exactly when the run normalises. Written into a temporary
    sibling folder and renamed, so a model folder is always complete.
    """
    path = Path(path)
    if normalises(args) != (vecnormalize is not None):
        raise ValueError(f"save_model: the config {'normalises' if normalises(args) else 'does not normalise'} "
                         "observations or rewards; pass vecnormalize exactly then")
    tmp = path.with_name(f".tmp_{path.name}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    write_tensors(tmp / POLICY_FILE, network.state_dict())
    save_config(tmp / CONFIG_FILE, algo, args)
    if vecnormalize is not None:
        save_vecnormalize(vecnormalize, tmp / NORM_FILE)
    write_json(tmp / META_FILE, {
        "format": FORMAT, "format_version": FORMAT_VERSION, "algo": algo,
        "observation_shape": [int(v) for v in observation_shape], "action_shape": [int(v) for v in action_shape],
        "action_bounds": ACTION_BOUNDS, "num_timesteps": int(num_timesteps), "written_by": versions(),
    })
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)
    return path
