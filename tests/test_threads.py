"""The measured thread rule (``SimParams.num_threads = "auto"``, :mod:`apc_env.core.threads`) on a fake
clock: threads kept where they pay and through a stall, dropped at once when they stop paying, and on a machine that
stays busy probed so rarely that the probes cost next to nothing. The real kernels' bits do not
depend on the rule (tests/test_fused.py, tests/test_kernels.py hold threads to serial)."""

from __future__ import annotations

import math

import pytest

from apc_env.core import threads

N_FARMS = 1024


class FakeMachine:
    """A clock that kernels advance by their cost: ``serial_s`` and ``threaded_s`` a farm."""

    def __init__(self, serial_s: float = 1e-6, threaded_s: float = 0.6e-6) -> None:
        self.now_s, self.serial_s, self.threaded_s = 0.0, serial_s, threaded_s
        self.calls = {"serial": 0, "threaded": 0}

    def timer(self) -> float:
        return self.now_s

    def serial(self, n: int) -> str:
        self.calls["serial"] += 1
        self.now_s += self.serial_s * n
        return "serial"

    def parallel(self, n: int) -> str:
        self.calls["threaded"] += 1
        self.now_s += self.threaded_s * n
        return "threaded"


@pytest.fixture
def machine(monkeypatch):
    """A fake machine with a pool of 2 threads, numba's own thread count left alone."""
    monkeypatch.setattr(threads, "pool_size", lambda: 2)
    monkeypatch.setattr(threads, "call_threaded", lambda n, kernel, *args: kernel(*args[:-1]))
    return FakeMachine()


class FakeCores:
    """/proc/stat and this process's CPU time on the fake machine's clock: ``others`` cores busy with
    other processes (our own calls keep one core busy, so they add to both and cancel)."""

    def __init__(self, machine: FakeMachine, others: float = 0.0) -> None:
        self.machine, self.others = machine, others
        self.busy_s, self.at_s = 0.0, 0.0

    def read_busy_s(self) -> float:
        now = self.machine.now_s
        self.busy_s += (now - self.at_s) * (1.0 + self.others)
        self.at_s = now
        return self.busy_s

    def cpu_time_s(self) -> float:
        return self.machine.now_s

    def monitor(self) -> threads.CoreMonitor:
        return threads.CoreMonitor(self.read_busy_s, self.cpu_time_s, cores=2)


def _chooser(machine: FakeMachine, allowed: bool = True, cores: FakeCores | None = None) -> threads.ThreadChooser:
    cores = cores or FakeCores(machine)
    return threads.ThreadChooser("auto", timer=machine.timer, allowed=lambda: allowed, clock=threads.ProbeClock(),
                                 monitor=cores.monitor())


def _calls(chooser: threads.ThreadChooser, machine: FakeMachine, n: int, n_farms: int = N_FARMS) -> list[str]:
    return [chooser.run("control", n_farms, machine.serial, machine.parallel, n_farms) for _ in range(n)]


def test_threads_kept_where_they_pay(machine):
    """Quiet cores: after the serial calls that time the serial kernel and the two readings of the
    cores' use a span apart, a first threaded call (not judged: it loads the kernel), a probe that
    pays, then threads, with a serial refresh a stretch."""
    chooser = _chooser(machine)
    got = _calls(chooser, machine, 2000)
    first = max(threads.FIRST_PROBE, math.ceil(threads.LOAD_INTERVAL_S / (machine.serial_s * N_FARMS)))
    probe = 1 + threads.PROBE_CALLS  # the first threaded call loads the kernel, then the probe's calls
    assert got[:first] == ["serial"] * first and got[first:first + probe] == ["threaded"] * probe
    assert chooser.threaded("control")
    refreshes = (2000 - first - probe) / (threads.REFRESH_CALLS + 2)  # each two serial calls
    assert got[first + probe:].count("serial") == pytest.approx(2 * refreshes, abs=2)


def test_threads_dropped_when_they_stop_paying_and_kept_through_stalls(machine):
    chooser = _chooser(machine)
    _calls(chooser, machine, 200)
    assert chooser.threaded("control")
    for slow in (2.0, 15.0, 15.0):  # a hiccup of twice serial, then stalls of 15 x (serial calls show them too)
        machine.threaded_s = slow * machine.serial_s
        _calls(chooser, machine, 1)
        machine.threaded_s = 0.6e-6
        assert _calls(chooser, machine, 1) == ["threaded"] and chooser.threaded("control")
    machine.threaded_s = 15.0 * machine.serial_s  # the cores are taken: every call is slow
    got = _calls(chooser, machine, 40)
    assert not chooser.threaded("control") and got.count("threaded") < 20
    assert _calls(chooser, machine, 100) == ["serial"] * 100  # and the next probe waits


def test_a_probe_ends_at_its_second_strike(machine):
    """A probe's call over ABORT_ABOVE x serial is a strike: one (a stall) does not fail the probe, a
    second within STRIKE_WINDOW threaded calls (taken cores) ends it at once."""
    first = max(threads.FIRST_PROBE, math.ceil(threads.LOAD_INTERVAL_S / (machine.serial_s * N_FARMS)))
    for strikes, kept in ((1, True), (2, False)):
        m = FakeMachine()
        chooser = _chooser(m)
        _calls(chooser, m, first + 1 + threads.PROBE_CALLS // 2 + 2)  # serial, the loading call, into the counted half
        for _ in range(strikes):
            m.threaded_s = 15.0 * m.serial_s
            _calls(chooser, m, 1)
            m.threaded_s = 0.6e-6
            _calls(chooser, m, 1)
        _calls(chooser, m, threads.PROBE_CALLS)
        assert chooser.threaded("control") is kept


def test_strikes_far_apart_do_not_add_up(machine):
    """A strike in a probe and one in the grace calls after the next refresh, a stretch of threaded calls
    apart: two stalls, not taken cores (every threaded call moves the strikes' window)."""
    first = max(threads.FIRST_PROBE, math.ceil(threads.LOAD_INTERVAL_S / (machine.serial_s * N_FARMS)))
    chooser = _chooser(machine)
    _calls(chooser, machine, first + 1 + threads.PROBE_CALLS - 2)
    machine.threaded_s = 15.0 * machine.serial_s  # a stall near the end of the probe
    _calls(chooser, machine, 1)
    machine.threaded_s = 0.6e-6
    while chooser._mode.probe_left > 0:
        _calls(chooser, machine, 1)
    assert chooser.threaded("control")
    while chooser._mode.grace_left == 0:  # threaded, then the serial refresh, then its grace calls
        _calls(chooser, machine, 1)
    _calls(chooser, machine, 1)  # the kernel's first call after the refresh places the data (not judged)
    machine.threaded_s = 15.0 * machine.serial_s
    _calls(chooser, machine, 1)
    assert chooser.threaded("control")


def test_a_busy_machine_is_probed_rarely(machine):
    """Threads 15 x slower than serial (beside one busy process per core): every probe fails,
    each failure doubles the wait up to MAX_WAIT_S, and over a long run the probes cost well
    under a hundredth of the time."""
    machine.threaded_s = 15.0 * machine.serial_s
    chooser = _chooser(machine)
    got = _calls(chooser, machine, 200_000)  # 204.8 s of serial calls at 1 ms each
    probes = (got.count("threaded") - 1) // 2  # the first threaded call loads the kernel; a probe ends at its second
    waits = [threads.FIRST_WAIT_S * 2 ** k for k in range(20)]
    expected = 1 + sum(1 for k in range(20) if sum(min(w, threads.MAX_WAIT_S) for w in waits[:k + 1]) < 204.8)
    assert probes == pytest.approx(expected, abs=1)
    wasted_s = probes * (machine.threaded_s - machine.serial_s) * N_FARMS
    assert wasted_s / machine.now_s < 0.005
    assert not chooser.threaded("control")


def test_small_batches_and_other_threads_never_run_threaded(machine):
    chooser = _chooser(machine)
    assert set(_calls(chooser, machine, 500, n_farms=threads.AUTO_MIN_FARMS - 1)) == {"serial"}
    blocked = _chooser(machine, allowed=False)  # a forked child, a second Python thread
    assert set(_calls(blocked, machine, 500)) == {"serial"}
    assert machine.calls["threaded"] == 0


def test_a_fixed_count_is_kept_whatever_the_times(machine):
    machine.threaded_s = 15.0 * machine.serial_s
    chooser = threads.ThreadChooser(2, timer=machine.timer, allowed=lambda: True, clock=threads.ProbeClock())
    assert set(_calls(chooser, machine, 300)) == {"threaded"}
    serial = threads.ThreadChooser(1, timer=machine.timer, allowed=lambda: True, clock=threads.ProbeClock())
    assert set(_calls(serial, machine, 300)) == {"serial"}


def test_threads_that_win_probes_and_lose_soon_after_are_probed_more_and_more_rarely(machine):
    """Cores busy now and then: threads run 0.6 x serial through each probe and a few calls after
    it, then 15 x. Each such stretch counts as a failure, so the waits double as for failed probes,
    and over a long run the threads' slow calls cost under a hundredth of the time."""
    chooser = _chooser(machine)
    clock = chooser._clock
    fast_left, extra_s = [0], [0.0]

    def parallel(n: int) -> str:
        machine.calls["threaded"] += 1
        slow = fast_left[0] <= 0
        fast_left[0] -= 1
        cost_s = (15.0 * machine.serial_s if slow else 0.6e-6) * n
        machine.now_s += cost_s
        extra_s[0] += cost_s - machine.serial_s * n
        return "threaded"

    waits = []
    for _ in range(200_000):
        if not chooser.threaded("control"):
            fast_left[0] = 1 + threads.PROBE_CALLS + 3  # the probe wins, the threads after it last 3 calls
        chooser.run("control", N_FARMS, machine.serial, parallel, N_FARMS)
        if not waits or waits[-1] != clock.wait_s:
            waits.append(clock.wait_s)
    assert waits[-1] == threads.MAX_WAIT_S and waits == sorted(waits)
    assert extra_s[0] / machine.now_s < 0.01


def test_threads_only_on_free_cores_and_dropped_when_another_process_starts(machine):
    """The cores' use (/proc/stat less our own CPU time): beside a process using a core no probe
    runs at all, even where the threads' calls alone would pass for faster; when one starts while
    threaded, the next reading ends threads; when it stops, threads come back."""
    cores = FakeCores(machine, others=1.0)
    chooser = _chooser(machine, cores=cores)
    assert set(_calls(chooser, machine, 2000)) == {"serial"}
    cores.others = 0.0
    _calls(chooser, machine, 300)
    assert chooser.threaded("control")
    cores.others = 1.0
    got = _calls(chooser, machine, 500)
    spell = int(threads.LOAD_INTERVAL_S / (machine.threaded_s * N_FARMS)) + 2  # at most a span to see it
    assert "threaded" not in got[spell:] and not chooser.threaded("control")
    cores.others = 0.1  # a daemon's blip: still free
    _calls(chooser, machine, 300)
    assert chooser.threaded("control")


def test_a_stale_reading_is_not_trusted(machine):
    """A reading older than LOAD_STALE_S says nothing of now: the monitor reads again and answers at the
    next reading, a span later, so threads never start on a picture of the machine from before."""
    cores = FakeCores(machine)
    monitor = cores.monitor()
    assert monitor.others_cores(machine.now_s) is None  # one reading: no span yet
    machine.now_s += 1.5 * threads.LOAD_INTERVAL_S
    assert monitor.others_cores(machine.now_s) == pytest.approx(0.0)
    machine.now_s += 10 * threads.LOAD_STALE_S
    cores.others = 2.0
    assert monitor.others_cores(machine.now_s) is None and not monitor.free_for(2, machine.now_s)
    machine.now_s += 1.5 * threads.LOAD_INTERVAL_S
    assert monitor.others_cores(machine.now_s) == pytest.approx(2.0) and not monitor.free_for(2, machine.now_s)
    assert threads.CoreMonitor(None).others_cores(0.0) is None  # no /proc/stat: never free, "auto" is serial
