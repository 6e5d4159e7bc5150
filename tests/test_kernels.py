"""The compiled kernels against the numpy reference, threads, processes and the disk cache.

Tolerances: open loop (a fixed demand sequence) every float quantity of the state agrees
within 1e-9 relative plus an absolute floor of 1e-9 times that quantity's largest
magnitude over the run (pitch and the integrators pass through zero), and the flags are
equal. Closed loop (a baseline feeds back the measurements), a saturation switch can flip
on the last bit, so the metrics agree within 1e-6 relative.
"""

from __future__ import annotations

import multiprocessing as mp

import numba
import numpy as np
import pytest

from apc_env.core import FarmConditions, FarmModel, SimParams, grid_layout
from apc_env.core import kernels, threads
from apc_env.core.state import CTL_FIELDS, WAKE_FIELDS
from apc_env.core.wake import WakeParams

RTOL = 1e-9
FLOOR = 1e-9  # times the largest magnitude of the quantity over the run


def run_both(cond, demands, sim_kw=None, duration_s=None, record_every=1):
    """Trajectories of every state quantity under the same open-loop demands, per backend."""
    out = {}
    for backend in ("numpy", "numba"):
        model = FarmModel(SimParams(backend=backend, **(sim_kw or {})))
        rngs = [np.random.default_rng(100 + b) for b in range(cond.batch_size)]
        duration = duration_s or demands.shape[0] * model.sim.control_dt_s
        state = model.reset(cond, demands[0], rngs, duration)
        rec = {name: [] for name in CTL_FIELDS + WAKE_FIELDS + ("saturated", "in_service")}
        for k, d in enumerate(demands):
            model.step(state, d)
            if k % record_every == 0:
                for name in rec:
                    rec[name].append(np.array(getattr(state, name), copy=True))
        out[backend] = {name: np.array(v) for name, v in rec.items()}
    return out["numpy"], out["numba"]


def assert_agree(ref, got):
    for name in ref:
        if ref[name].dtype == bool:
            assert np.array_equal(ref[name], got[name]), name
        else:
            floor = FLOOR * max(np.max(np.abs(ref[name])), 1e-300)
            np.testing.assert_allclose(got[name], ref[name], rtol=RTOL, atol=floor, err_msg=name)


def test_open_loop_paper_episode_agrees():
    """The paper's farm at 12.75 m/s for a full 1000 s episode, demands stepped every 10 s."""
    cond = FarmConditions(grid_layout(3, 3, 5.0)[None], [12.75], [270.0], [0.08], [0.0])
    rng = np.random.default_rng(7)
    demands = np.repeat(rng.uniform(1.5e6, 4.8e6, (1000, 1, 1, 9)), 10, axis=1).reshape(10_000, 1, 9)
    ref, got = run_both(cond, demands, record_every=7)
    assert ref["saturated"].any() and not ref["saturated"].all()  # the flags are exercised
    assert_agree(ref, got)


def test_open_loop_mixed_batch_agrees():
    """Mixed layouts, directions, turbulence, fluctuations, two substeps, direction changes and trips."""
    xy = np.stack([grid_layout(3, 3, 5.0), grid_layout(3, 3, 6.0), grid_layout(3, 3, 5.0), grid_layout(3, 3, 4.0)])
    times = np.array([[0.0, 0.0, 0.0], [0.0, 40.0, 80.0], [0.0, 20.0, 20.0], [0.0, 0.0, 0.0]])
    dirs = np.array([[270.0] * 3, [265.0, 285.0, 250.0], [280.0, 300.0, 300.0], [300.0] * 3])
    trips = np.full((4, 9), np.inf)
    trips[1, 0], trips[2, 4], trips[3, 2] = 30.0, 0.0, 55.5
    cond = FarmConditions(xy, [12.25, 13.0, 11.0, 15.0], dirs[:, 0], [0.07, 0.08, 0.06, 0.1], [0.0, 0.03, 0.05, 0.0],
                          direction_times_s=times, direction_deg=dirs, trip_time_s=trips)
    rng = np.random.default_rng(3)
    demands = np.repeat(rng.uniform(1e6, 4.5e6, (120, 1, 4, 9)), 10, axis=1).reshape(1200, 4, 9)
    ref, got = run_both(cond, demands, sim_kw={"n_substeps": 2}, duration_s=150.0)
    assert not ref["in_service"][-1, 1, 0] and not ref["in_service"][:, 2, 4].any()
    assert_agree(ref, got)


def test_open_loop_jensen_agrees():
    cond = FarmConditions(grid_layout(3, 3, 5.0)[None], [12.0], [275.0], [0.06], [0.0])
    demands = np.random.default_rng(2).uniform(2e6, 5e6, (600, 1, 9))
    ref, got = run_both(cond, demands, sim_kw={"wake": WakeParams(velocity_model="jensen")})
    assert_agree(ref, got)


def test_open_loop_disk_rotor_grid_agrees():
    """The equal-area disk sampling (12 points in rings: 11 classes of equal r^2, most of one point)."""
    cond = FarmConditions(grid_layout(3, 3, 5.0)[None], [12.5], [268.0], [0.08], [0.02])
    demands = np.random.default_rng(4).uniform(2e6, 5e6, (400, 1, 9))
    ref, got = run_both(cond, demands, sim_kw={"wake": WakeParams(rotor_grid="disk")})
    assert_agree(ref, got)


def test_steady_points_equal_numpy_bitwise_and_reset_states_too():
    """The compiled steady solver (resets) gives numpy's bits, both branches and the edges of the
    wind range, zero and rated demands; a compiled reset (steady points, ambient and rotor wind
    compiled) starts the state numpy's reset starts, to the bit."""
    compiled, reference = FarmModel(SimParams(backend="numba")), FarmModel(SimParams(backend="numpy"))
    rng = np.random.default_rng(3)
    wind = rng.uniform(3.0, 25.0, (300, 9))
    wind[0] = [3.0, 25.0, 11.4, 11.5, 8.0, 10.0, 12.0, 13.0, 18.0]
    demand = rng.uniform(0.0, 5.5e6, (300, 9))
    demand[1], demand[2] = 0.0, 5e6
    got, ref = compiled.steady_operating_point(wind, demand), reference.steady_operating_point(wind, demand)
    assert set(got) == set(ref)
    for key in ref:
        assert got[key].shape == ref[key].shape and got[key].dtype == ref[key].dtype, key
        assert np.array_equal(got[key], ref[key]), key
    assert ref["saturated"].any() and not ref["saturated"].all()
    assert (ref["pitch_rad"] > 0).any() and (ref["pitch_rad"] == 0).any()  # both branches
    scalar = compiled.steady_operating_point(np.float64(9.0), 5e6)
    assert scalar["power_w"].shape == () and scalar["power_w"] == reference.steady_operating_point(np.float64(9.0), 5e6)["power_w"]
    # the rotor wind too (its ambient fluctuations and wake turbulence): the reset's compiled wind is numpy's
    for fluctuation in ([0.0, 0.0], [0.06, 0.0]):
        cond = FarmConditions(np.stack([grid_layout(3, 3, 5.0)] * 2), [9.0, 14.0], [270.0, 262.0], [0.08, 0.06],
                              fluctuation)
        states = [m.reset(cond, np.full((2, 9), 3e6), [np.random.default_rng(b) for b in range(2)], 30.0)
                  for m in (reference, compiled)]
        assert states[1].wake_xi is not None and (fluctuation[0] == 0) == (states[1].fluct is None)
        for name in CTL_FIELDS + WAKE_FIELDS + ("saturated", "in_service"):
            assert np.array_equal(getattr(states[0], name), getattr(states[1], name)), name


@pytest.mark.parametrize("grid", ["floris", "disk"])
def test_point_classes_partition_points_at_equal_squared_distance(grid):
    """The compiled tick's classes: a partition of the points, each of one lateral offset and one
    squared vertical offset to the bit; the floris grid's +-R/2 rows share theirs (6 classes of 9)."""
    from apc_env.core.wake.geometry import point_classes, rotor_points

    points = rotor_points(WakeParams(rotor_grid=grid), 63.0)
    members, starts = point_classes(points)
    assert sorted(members.tolist()) == list(range(len(points))) and starts[0] == 0 and starts[-1] == len(points)
    keys = [{(points[m, 0], points[m, 1] ** 2) for m in members[a:b]} for a, b in zip(starts[:-1], starts[1:])]
    assert all(len(k) == 1 for k in keys) and len(set().union(*keys)) == len(keys)
    if grid == "floris":
        assert len(keys) == 6


@pytest.mark.parametrize("n_farms", [1, 3, 8, 9, 700, 1024])
def test_slabs_cover_every_farm_once_in_order(n_farms):
    """The parallel kernels' split (:mod:`apc_env.core.slabs`): consecutive slabs that together
    hold each farm exactly once, never more slabs than farms, none empty inside the batch."""
    from apc_env.core.slabs import slab_bounds, slab_count

    count = slab_count(n_farms, 8)
    bounds = [slab_bounds(n, n_farms, count) for n in range(count)]
    farms = [b for b0, b1 in bounds for b in range(b0, b1)]
    assert 1 <= count <= min(n_farms, 8) and farms == list(range(n_farms))
    assert all(b0 < b1 for b0, b1 in bounds if b0 < n_farms)


def test_closed_loop_baselines_agree():
    """CCL+TCL on paper_12.75 (two seeds, full episode): every metric within 1e-6 relative."""
    from apc_env.evaluation import evaluate
    from baselines import make_baseline

    def factory(layout):
        return make_baseline("ccl_tcl", layout)

    res = {b: evaluate(factory, "paper_12.75", (0, 1), env_kwargs={"sim": SimParams(backend=b)}) for b in ("numpy", "numba")}
    for ref, got in zip(res["numpy"], res["numba"]):
        for key, value in ref.metrics.items():
            np.testing.assert_allclose(got.metrics[key], value, rtol=1e-6, atol=1e-9, err_msg=key)


def _hash_run(num_threads: int, n_farms: int = 24) -> str:
    import hashlib

    xy = np.broadcast_to(grid_layout(3, 3, 5.0), (n_farms, 9, 2))
    speeds = np.linspace(10.0, 15.0, n_farms)
    cond = FarmConditions(xy, speeds, np.linspace(260.0, 280.0, n_farms), np.full(n_farms, 0.08), np.zeros(n_farms))
    model = FarmModel(SimParams(num_threads=num_threads))
    state = model.reset(cond, np.full((n_farms, 9), 2.5e6), [np.random.default_rng(b) for b in range(n_farms)], 60.0)
    demands = np.random.default_rng(0).uniform(1e6, 5e6, (300, n_farms, 9))
    h = hashlib.sha256()
    for d in demands:
        model.step(state, d)
        h.update(state.ctl.tobytes())
    h.update(state.wake.tobytes())
    return h.hexdigest()


def _child_hash(queue) -> None:
    queue.put((threads.threads_allowed(), _hash_run(2)))


_POOL = numba.config.NUMBA_NUM_THREADS


@pytest.mark.skipif(_POOL < 2, reason="numba has one thread here")
def test_parallel_kernels_equal_serial_bitwise_and_forked_children_run_serial():
    """prange over farms changes nothing, bit for bit; a child forked after numba started its
    threads (the workqueue layer is not fork-safe) runs the serial kernels and still agrees."""
    serial = _hash_run(1)
    assert _hash_run(2) == serial
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child_hash, args=(queue,))
    child.start()
    allowed, child_hash = queue.get(timeout=120)
    child.join(timeout=60)
    assert child.exitcode == 0
    assert not allowed and child_hash == serial


def test_threads_by_the_rule_or_as_asked():
    """``"auto"`` (the measured rule, tests/test_threads.py) by default; serial or a fixed count on
    request, within numba's pool; a bad request is refused before any work."""
    assert SimParams().num_threads == "auto" and FarmModel().thread_chooser.auto
    assert FarmModel(SimParams(num_threads=1)).thread_chooser.fixed_threads(100_000) == 1
    for bad in (0, -1, 1.5, True, "2", "Auto", None):
        with pytest.raises(ValueError, match="num_threads"):
            SimParams(num_threads=bad)
    with pytest.raises(ValueError, match="numpy backend runs serial"):
        SimParams(num_threads=2, backend="numpy")
    with pytest.raises(ValueError, match=f"numba has {_POOL} thread"):
        FarmModel(SimParams(num_threads=_POOL + 1))
    if _POOL >= 2:
        chooser = FarmModel(SimParams(num_threads=2)).thread_chooser
        assert chooser.fixed_threads(1) == 1 and chooser.fixed_threads(2) == 2  # fewer farms than threads: serial


@numba.njit(parallel=True)
def _threads_inside(out):  # pragma: no cover - compiled; not cached: it asks numba for its count
    for i in numba.prange(out.size):
        out[i] = numba.get_num_threads()


@pytest.mark.skipif(_POOL < 2, reason="numba has one thread here")
def test_call_threaded_sets_the_count_for_the_call_only():
    from apc_env.core.slabs import call_threaded

    saved = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        out = np.zeros(8)
        call_threaded(2, _threads_inside, out)
        assert np.all(out == 2) and numba.get_num_threads() == 1  # the caller's count is put back
    finally:
        numba.set_num_threads(saved)


def test_compiled_by_default_and_cached_on_disk():
    assert SimParams().backend == "numba"
    with pytest.raises(ValueError, match="backend"):
        SimParams(backend="jax")
    model = FarmModel()
    state = model.reset(FarmConditions(grid_layout(2, 1, 5.0)[None], [12.0], [270.0], [0.08], [0.0]),
                        np.full((1, 2), 2e6), [np.random.default_rng(0)])
    for _ in range(10):
        model.step(state, np.full((1, 2), 2e6))
    for kernel in (kernels._control_serial, kernels._wake_serial):
        assert kernel._cache._cache_file._index_path.endswith(".nbi")
        assert kernel.stats.cache_hits or kernel.stats.cache_misses  # loaded from, or written to, disk


def test_arrays_read_before_a_step_keep_their_values():
    model = FarmModel()
    cond = FarmConditions(grid_layout(3, 1, 5.0)[None], [12.0], [270.0], [0.08], [0.0])
    state = model.reset(cond, np.full((1, 3), 2e6), [np.random.default_rng(0)])
    power = state.power_w
    before = power.copy()
    for _ in range(3):
        model.step(state, np.full((1, 3), 4e6))
    assert np.array_equal(power, before) and not np.array_equal(state.power_w, before)


# ---------------------------------------------------------------------- memory
def test_state_bytes_follow_the_formula_and_fit_64_kb_per_paper_farm():
    from apc_env.core import estimate_state_nbytes
    from apc_env.core.memory import history_len_for

    model = FarmModel()
    cond = FarmConditions(grid_layout(3, 3, 5.0)[None], [12.75], [270.0], [0.08], [0.0])
    state = model.reset(cond, np.full((1, 9), 2.5e6), [np.random.default_rng(0)], 1000.0)
    for _ in range(12):
        model.step(state, np.full((1, 9), 2.5e6))
    length = state.hist.shape[1]
    assert length == history_len_for(10 * 126.0, 12.75) == 101  # sized to the longest lag, row 1 to row 3
    slots = state.wake_pairs[3][1].shape[2]  # the compiled tick's pair tables: 2 upstream rotors at most
    assert slots == 2 and state.nbytes() == estimate_state_nbytes(1, 9, 1000.0, length, wake_pair_slots=slots) <= 64_000
    # linear in turbines and in episode length
    long = model.reset(cond, np.full((1, 9), 2.5e6), [np.random.default_rng(0)], 2000.0)
    for _ in range(12):
        model.step(long, np.full((1, 9), 2.5e6))
    assert long.nbytes() - state.nbytes() == 9 * 1000 * 4


def test_vector_env_refuses_a_batch_that_does_not_fit(monkeypatch):
    """The check runs before anything is allocated: a patched-low limit refuses 100,000 farms."""
    import gymnasium as gym

    import apc_env  # noqa: F401
    from apc_env.core import memory
    from apc_env.envs import vector_env

    def never(*args, **kwargs):
        raise AssertionError("allocated before the memory check")

    monkeypatch.setattr(memory, "available_memory_bytes", lambda: 2 * 10**9)
    monkeypatch.setattr(vector_env, "EpisodeBatch", never)
    with pytest.raises(MemoryError, match=r"100000 farms .* needs about 14\.32 GB, more than 50% of the 2\.00 GB"):
        gym.make_vec("apc_env/WakedFarm-v0", num_envs=100_000, vectorization_mode="vector_entry_point",
                     scenario="paper_13")
