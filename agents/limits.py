"""The limits of the model and checkpoint formats: every size a folder declares is checked against them first.

A model folder or a checkpoint may come from a stranger, so nothing it declares is believed
before it is compared with these bounds: the spaces' shapes in ``model.json``, the network's
layer widths and total parameter count (from ``config.yaml``, before the network is built),
each file's byte size (on the opened descriptor, before it is read), a safetensors header's
length and every tensor's extent in it (against the file's real size), each ``.npz``
member's compressed and uncompressed sizes and its ``.npy`` header (before its data are
read), the JSON files' nesting. With them, loading any folder takes a bounded time and
memory (``tests/test_model_fuzz.py`` measures both). The limits are generous: the shipped
agents are 100 to 1,000 times smaller. ``docs/model_format.md`` lists them for users.
"""

from __future__ import annotations

MiB = 1 << 20

# ---------------------------------------------------------------- what a model declares
MAX_OBSERVATION_SIZE = 65_536
"""The most elements of a model's observation (its network input, after features and frame stacking);
the shipped agents take 25 to 103."""
MAX_ACTION_SIZE = 1_024
"""The most elements of a model's action (one per turbine for a single-agent network, 1 for a shared one)."""
MAX_SHAPE_DIMS = 4
"""The most dimensions of a declared space shape (the env's spaces are 1-D)."""
MAX_LAYERS = 16
"""The most hidden layers in ``net_arch``."""
MAX_LAYER_WIDTH = 4_096
"""The widest hidden layer of ``net_arch`` (and an LSTM's ``lstm_hidden_size``)."""
MAX_PARAMETERS = 4_000_000
"""The most parameters of a model's network (float32: 16 MB), computed from the config before it is built;
the shipped agents have 529 to 22,291, SB3's default SAC ([256, 256]) on 100 inputs and 9 actions 473,110.
It also bounds the time to build one: PPO's orthogonal initialisation is cubic in the width."""
MAX_STATISTIC = 1e12
"""The largest magnitude of a normalisation mean, and of a standard deviation (a variance up to its square):
the env's observation features are of order one (the shipped means are below 1.01, the variances below 0.4),
and a mean of 1e308 would overflow the normaliser's arithmetic."""
MAX_TIMESTEPS = 10**15
"""The largest step count a model or checkpoint may record."""

# ---------------------------------------------------------------- file sizes (bytes)
MAX_JSON_BYTES = 1 * MiB
"""``model.json`` (the shipped ones are 300 bytes)."""
MAX_STATE_JSON_BYTES = 16 * MiB
"""A checkpoint's ``state.json`` (Python's generator and the trees of the envs: 30 kB for a 2-farm run)."""
MAX_JSON_DEPTH = 64
"""The deepest nesting of a JSON file (a checkpoint's state.json nests 22 deep)."""
MAX_POLICY_BYTES = 64 * MiB
"""``policy.safetensors`` (MAX_PARAMETERS float32 tensors are 16 MB)."""
MAX_OPTIMIZER_BYTES = 128 * MiB
"""A checkpoint's ``optimizers.safetensors`` (Adam's two moments of every network's parameters)."""
MAX_SAFETENSORS_HEADER_BYTES = 1 * MiB
"""A safetensors file's JSON header (100 bytes per tensor; safetensors' own limit is 100 MB)."""
MAX_TENSORS = 4_096
"""The most tensors in one safetensors file (the shipped policies hold 4 to 13)."""
MAX_NORM_BYTES = 16 * MiB
"""``vecnormalize.npz``, compressed and uncompressed (two float64 arrays of the observation's size)."""
MAX_CHECKPOINT_ARRAY_BYTES = 64 * MiB
"""A checkpoint's ``arrays.npz`` without its replay buffer, uncompressed (envs, wrappers, generators: 80 kB
for a 2-farm run). A replay buffer (SAC) may add exactly the bytes its run's config needs
(``buffer_size`` transitions of the model's spaces, :func:`agents.checkpoint.replay_bytes`)."""
MAX_NPZ_MEMBERS = 4_096
"""The most arrays in one ``.npz`` (a checkpoint of a 2-farm run holds about 60)."""
MAX_NPY_HEADER_BYTES = 10_000
"""An ``.npy`` member's header (numpy's own default limit)."""
MAX_ARRAY_DIMS = 32
"""The most dimensions of an array in an ``.npz`` (numpy's limit is 64)."""

__all__ = [name for name in dir() if name.startswith("MAX_")]
