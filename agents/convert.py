"""Convert an SB3 model zip of apc-bench 0.1 into a model folder: once, and only for a file you trust.

``apc-bench convert-model MODEL.zip --out DIR`` is the one command of apc-bench that
unpickles: it reads the zip's ``policy.pth`` with ``torch.load(weights_only=True)``, torch's
restricted unpickler, which only builds tensors but still parses a pickle. Nothing else of
the zip is unpickled: ``data`` is parsed as JSON for the two spaces' shapes and step count,
and ``pytorch_variables.pth`` and the optimizer states are not read (a converted model is
for acting; a run resumes from its own checkpoints). The config and the normalisation
statistics come from the zip's folder (``config.yaml``, ``vecnormalize.npz``), as
``apc-bench train`` saved them, or from ``--config`` / ``--normalization``. The network is
rebuilt from the config and the tensors must fit it exactly, so the converted model acts
exactly as the zip did.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path
from typing import Any

from apc_env.safeio import UnsafeFileError, excerpt, open_regular

from . import limits
from .algos import script
from .config import load_agent_config
from .loading import build_network
from .modelfile import ModelFolder, load_tensors_into, normalises, save_model
from .normalization import FILE_NAME as NORM_FILE
from .normalization import read_stats
from .safefiles import ModelFileError, parse_json

WARNING = ("convert-model reads policy.pth with torch's restricted unpickler (torch.load weights_only=True): "
           "run it only on files you trust")


MAX_ZIP_BYTES = 4 * limits.MAX_POLICY_BYTES
"""The largest SB3 zip converted (its policy.pth holds the network's tensors; SAC's optimizer states too)."""


def _zip_members(path: Path) -> tuple[dict[str, Any], bytes]:
    """The zip's ``data`` (parsed as JSON) and the bytes of its ``policy.pth``, each size checked before it is read."""
    try:
        with open_regular(path, MAX_ZIP_BYTES, "model zip") as f, zipfile.ZipFile(f) as z:
            names = set(z.namelist())
            for member in ("data", "policy.pth"):
                if member not in names:
                    raise ModelFileError(f"{path}: not an SB3 model zip (no {member!r} member)")
            for member, most in (("data", limits.MAX_STATE_JSON_BYTES), ("policy.pth", limits.MAX_POLICY_BYTES)):
                size = z.getinfo(member).file_size
                if size > most:
                    raise ModelFileError(f"{path}: member {member!r} holds {size:,} bytes uncompressed (at most {most:,})")
            raw, pth = z.read("data"), z.read("policy.pth")
    except UnsafeFileError as err:
        raise ModelFileError(str(err)) from None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError, RuntimeError) as err:
        if isinstance(err, ModelFileError):
            raise
        raise ModelFileError(f"{path}: not a readable zip file ({excerpt(str(err), 80)})") from None
    try:
        data = parse_json(raw, f"{path}: its 'data' member")
    except ModelFileError:
        raise ModelFileError(f"{path}: its 'data' member is not JSON (not converted: it would need unpickling)") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"{path}: its 'data' member is not a JSON object")
    return data, pth


def _shape(path: Path, data: dict[str, Any], key: str) -> tuple[int, ...]:
    entry = data.get(key)
    shape = entry.get("_shape") if isinstance(entry, dict) else None
    try:
        shape = json.loads(shape) if isinstance(shape, str) and len(shape) < 200 else shape
        if not isinstance(shape, list) or not 0 < len(shape) <= limits.MAX_SHAPE_DIMS:
            raise TypeError
        out = tuple(int(v) for v in shape if type(v) is int and v > 0)
        if len(out) != len(shape):
            raise TypeError
    except (TypeError, ValueError):
        raise ModelFileError(f"{path}: data entry {key!r} has no readable shape") from None
    most = limits.MAX_OBSERVATION_SIZE if key == "observation_space" else limits.MAX_ACTION_SIZE
    if math.prod(out) > most:
        raise ModelFileError(f"{path}: data entry {key!r} has {math.prod(out):,} elements (at most {most:,})")
    return out


def _policy_tensors(path: Path, raw: bytes) -> dict[str, Any]:
    import pickle

    import torch

    try:
        tensors = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError) as err:
        raise ModelFileError(f"{path}: policy.pth holds something other than plain tensors ({_reason(err)}); "
                             "not converted") from None
    if not isinstance(tensors, dict) or not all(isinstance(k, str) and torch.is_tensor(v) for k, v in tensors.items()):
        raise ModelFileError(f"{path}: policy.pth is not a mapping of names to tensors; not converted")
    return tensors


def _reason(err: BaseException) -> str:
    """What torch's restricted unpickler refused, without its advice on how to bypass the check."""
    text = " ".join(str(err).split())
    marker = "WeightsUnpickler error:"
    if marker in text:
        text = text.split(marker, 1)[1].split(" Please", 1)[0].strip()
    elif "Weights only load failed" in text:
        text = "torch's restricted unpickler refused it"
    return text[:200] or type(err).__name__


def convert(zip_path: str | Path, out_dir: str | Path, config: str | Path | None = None,
            normalization: str | Path | None = None) -> Path:
    """Write the model folder ``out_dir`` from an apc-bench 0.1 SB3 zip (see the module docstring)."""
    path = Path(zip_path)
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out}: exists and is not an empty folder; give a new one")
    cfg = Path(config) if config is not None else path.parent / "config.yaml"
    if not cfg.is_file():
        raise ValueError(f"{path}: no config.yaml beside it; give the run's config with --config")
    algo, args = load_agent_config(cfg)
    stats = None
    if normalises(args):
        npz = Path(normalization) if normalization is not None else path.parent / NORM_FILE
        if not npz.is_file():
            raise ValueError(f"{path}: the run normalised observations but there is no {NORM_FILE} beside it; "
                             "give it with --normalization")
    data, raw = _zip_members(path)
    obs_shape, act_shape = _shape(path, data, "observation_space"), _shape(path, data, "action_space")
    if normalises(args):
        stats = read_stats(npz, args, obs_shape)
    steps = data.get("num_timesteps")
    steps = steps if type(steps) is int and 0 <= steps <= limits.MAX_TIMESTEPS else 0
    count = script(algo).parameter_count(args, obs_shape, act_shape)
    if count > limits.MAX_PARAMETERS:
        raise ModelFileError(f"{cfg}: net_arch {excerpt(args.net_arch, 40)} on {path}'s spaces makes a network of "
                             f"{count:,} parameters (at most {limits.MAX_PARAMETERS:,})")
    folder = ModelFolder(out, algo, args, obs_shape, act_shape, steps)
    network = build_network(folder)
    load_tensors_into(network, _policy_tensors(path, raw), path / "policy.pth")
    return save_model(out, algo, args, network, obs_shape, act_shape, stats, steps)
