"""The daemon's lifecycle under process chaos: the real daemon on the simulated rig.

kill -9 of the control process, of the twin process and of the manager, SIGSTOP of the
control process, a second daemon on the same socket or state directory, control processes
that cannot start, a reset whose new control process starts slowly. Each chaos test checks
that the valve ends at the safe voltage (what the twin process applies), that the loop
keeps its period where it survives (or its successor after ``reset``), and that no
recorded byte is torn (the ticks file holds whole records). Status polls go over the
socket from the test's own process (a CLI process per poll costs seconds on a loaded
machine; the CLI's status is tested in test_daemon_hil).
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pam_rt.config import load_raw
from pam_rt.hal.sim_remote import TwinLayout, twin_segment_name
from pam_rt.runtime import recorder as rec
from pam_rt.runtime.shm import Segment
from tests.conftest import Daemon
from tests.paths import REPO_ROOT, SIM_CONFIG

from .test_daemon_hil import (
    LONG,
    REALTIME,
    SAFE_V,
    VIRTUAL,
    _reset,
    _start_tracking,
    _twin_valve,
    _wait_run,
)

pytestmark = pytest.mark.slow

#: The loop's period at config/sim.yaml's 1 kHz, us, and how far its median may drift.
PERIOD_US, PERIOD_TOL_US = 1000.0, 50.0
#: A second daemon must refuse within this long (the acceptance), s, beyond what starting
#: the program costs (``pam-rt daemon --help``: over 1 s itself on a loaded 2-core machine);
#: best of a few tries, so a moment of contention does not decide it. Each try measures
#: the program's start right before the refusal, and on a loaded machine (the start's wall
#: time a multiple of its CPU time) the bound stretches by that factor: a CPU hog on every
#: core stretches the start and the refusal alike (seconds each), a wait does not.
REFUSE_S, REFUSE_TRIES = 1.0, 3


def _wait(cond, timeout: float, what: str, poll: float = 0.05):
    t0 = time.monotonic()
    while True:
        v = cond()
        if v:
            return v
        assert time.monotonic() - t0 < timeout, what
        time.sleep(poll)


def _whole_records(d: Daemon, rid: str) -> None:
    """The run's ticks file holds whole records only, ticks consecutive."""
    header = rec.read_header(d.state_dir, rid)
    size = (d.state_dir / "runs" / rid / rec.TICKS_NAME).stat().st_size
    assert size % rec.dtype_from_json(header["dtype"]).itemsize == 0, size
    _, data = rec.load_run(d.state_dir, rid)
    assert len(data) and np.all(np.diff(data["tick"]) == 1)


def _keeps_period(d: Daemon) -> dict:
    """After a reset-timing, the running loop's median period is its nominal one."""
    d.cli("reset-timing")
    st = _wait(lambda: (s := d.request("status"))["tick"] and s["timing_us"]["period"]["p50"] and s,
               10, "no timing after reset-timing")
    time.sleep(0.5)
    st = d.request("status")
    assert abs(st["timing_us"]["period"]["p50"] - PERIOD_US) < PERIOD_TOL_US, st["timing_us"]
    assert not st["stale"], st
    return st


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _safe_after_fault(d: Daemon, fault: str) -> dict:
    st = _wait(lambda: (s := d.request("status"))["state"] == "FAULT" and s["fault"] == fault and s,
               10, f"no {fault}")
    assert st["stale"] and not st["control_alive"], st
    _wait(lambda: abs(_twin_valve(d.request("status")) - SAFE_V) < 1e-6, 2, "twin valve not safe")
    return st


# --------------------------------------------------------------------------- kills


def test_kill9_control_process_safe_then_reset_keeps_period(make_daemon, traj):
    d = make_daemon(REALTIME)
    started = _start_tracking(d, traj(LONG), 1.0)
    pid = d.request("status")["control_pid"]
    os.kill(pid, signal.SIGKILL)
    st = _safe_after_fault(d, "CONTROL_PROCESS_DIED")
    assert "confirmed" in st["fault_reason"] and st["safe_output_confirmed"] is True, st
    assert st["age_s"] >= 0.0
    _wait_run(d, started["run_id"])
    _whole_records(d, started["run_id"])
    assert not _alive(pid)  # reaped
    _reset(d)
    _keeps_period(d)


def test_sigstop_control_process_is_killed_as_hung_with_safe_output(make_daemon, traj):
    d = make_daemon(REALTIME)
    started = _start_tracking(d, traj(LONG), 1.0)
    pid = d.request("status")["control_pid"]
    assert abs(_twin_valve(d.request("status")) - SAFE_V) > 1e-3  # tracking: not the safe voltage
    os.kill(pid, signal.SIGSTOP)
    try:
        # alive but silent: its fields turn stale before the manager gives up on it
        _wait(lambda: d.request("status")["stale"], 5, "a stopped loop's status shown as live")
        st = _safe_after_fault(d, "CONTROL_PROCESS_DIED")
        assert "hung" in st["fault_reason"], st
    finally:
        if _alive(pid):
            os.kill(pid, signal.SIGCONT)
    assert not _alive(pid)
    _wait_run(d, started["run_id"])
    _whole_records(d, started["run_id"])
    _reset(d)
    _keeps_period(d)


def test_kill9_twin_is_reaped_and_latched_and_reset_restarts_it(make_daemon, traj):
    d = make_daemon(REALTIME)
    started = _start_tracking(d, traj(LONG), 1.0)
    twin_pid = _twin_pid(d)
    os.kill(twin_pid, signal.SIGKILL)
    st = _wait(lambda: (s := d.request("status"))["fault"] == "TWIN_PROCESS_DIED" and s, 10,
               "twin death not latched")
    # honest: nothing applies the valve, and the twin's last values are marked stale
    assert "safe voltage" not in st["fault_reason"] or "no safe" in st["fault_reason"], st
    assert st["twin"]["stale"] and st["twin"]["age_s"] >= 0.0, st["twin"]
    assert st["stale"] and not st["control_alive"]
    rc, out = d.cli("abort", check=False)  # the manager's own safe output: not confirmed
    assert rc == 0 and out["safe_output_confirmed"] is False, out
    _wait(lambda: not _alive(twin_pid), 5, "twin process not reaped (zombie)")
    _wait_run(d, started["run_id"])
    _whole_records(d, started["run_id"])
    _reset(d)
    st = d.request("status")
    assert st["fault"] is None and not st["twin"]["stale"], st
    assert _twin_pid(d) != twin_pid
    _wait(lambda: abs(_twin_valve(d.request("status")) - SAFE_V) < 1e-6, 5, "new twin not safe")
    _keeps_period(d)


def _twin_pid(d: Daemon) -> int:
    """The twin process's pid, from the segment it publishes."""
    seg = Segment(twin_segment_name(d.prefix))
    try:
        return int(np.ndarray((TwinLayout.WORDS,), np.int64, buffer=seg.buf)[TwinLayout.PID])
    finally:
        seg.close()


def test_kill9_manager_control_process_drives_safe_and_exits(make_daemon, traj):
    d = make_daemon(REALTIME)
    started = _start_tracking(d, traj(LONG), 1.0)
    pid = d.request("status")["control_pid"]
    twin_pid = _twin_pid(d)
    seg = Segment(twin_segment_name(d.prefix))  # stays mapped after the twin unlinks it
    f = np.ndarray((TwinLayout.WORDS,), np.float64, buffer=seg.buf)
    assert abs(f[TwinLayout.U_APPLIED] - SAFE_V) > 1e-3
    os.kill(d.proc.pid, signal.SIGKILL)
    d.proc.wait()
    _wait(lambda: not _alive(pid), 10, "control process outlived its manager")
    _wait(lambda: not _alive(twin_pid), 10, "twin process outlived its manager")
    assert f[TwinLayout.U_CMD] == pytest.approx(SAFE_V)  # the control's last write
    assert f[TwinLayout.U_APPLIED] == pytest.approx(SAFE_V), d.log()  # the twin applied it
    _whole_records(d, started["run_id"])
    del f
    seg.close()


# --------------------------------------------------------------------------- two daemons


def _children_of(pid: int) -> set[int]:
    """The live children of ``pid`` (every thread's), cheap enough to poll."""
    found = set()
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return found
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as fh:
                found.update(int(c) for c in fh.read().split())
        except OSError:
            continue
    return found


def _second_daemon(d: Daemon, socket_path, state_dir, prefix: str) -> tuple[int, float, str]:
    """Launch a second daemon; watch for any child of it while it runs (a control or
    twin process; its resource tracker would be one too: it creates no segment either).
    ``(exit code, seconds to exit, stderr)``."""
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "pam_rt.cli", "daemon", "--config",
                          str(d.config), "--socket", str(socket_path), "--state-dir",
                          str(state_dir), "--shm-prefix", prefix],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    spawned: set[int] = set()
    try:
        while p.poll() is None:
            spawned |= _children_of(p.pid)
            assert time.monotonic() - t0 < 20, "second daemon did not exit"
            time.sleep(0.01)
    finally:
        if p.poll() is None:  # it did not refuse: stop it (its children follow it)
            p.terminate()
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    took = time.monotonic() - t0
    err = p.stderr.read()
    assert not spawned, f"the second daemon spawned {spawned}: {err}"
    assert not [n for n in os.listdir("/dev/shm") if n.startswith(prefix)], err
    return p.returncode, took, err


def _program_start() -> tuple[float, float]:
    """What starting ``pam-rt daemon`` costs before it does anything: (wall time, stretch),
    s and the wall time over the CPU time it took (about 1 on an idle machine)."""
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "pam_rt.cli", "daemon", "--help"],
                   stdout=subprocess.DEVNULL, check=True)
    wall = time.monotonic() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    return wall, max(1.0, wall / max(cpu, 1e-3))


def test_second_daemon_refuses_within_1s_and_spawns_nothing(make_daemon, traj, tmp_path):
    d = make_daemon(REALTIME)
    started = _start_tracking(d, traj(LONG), 0.5)
    first = d.proc.pid
    cases = {"same socket and state dir": (d.socket, d.state_dir),
             "same socket": (d.socket, tmp_path / "other_state"),
             "same state dir": (tmp_path / "other.sock", d.state_dir)}
    for k, (sock, state) in enumerate(cases.values()):
        best = float("inf")
        for n in range(REFUSE_TRIES):
            base, stretch = _program_start()
            rc, took, err = _second_daemon(d, sock, state, f"pamrt_hil2_{os.getpid()}_{k}{n}")
            assert rc == 3 and f"pid {first}" in err and "refusing" in err, err
            assert len(err.strip().splitlines()) == 1, err  # one line naming the other
            best = min(best, (took - base) / stretch)
            if best < REFUSE_S:
                break
        assert best < REFUSE_S, (sock, state, best, base, stretch)
    st = d.request("status")  # the first daemon did not notice
    assert st["fault"] is None and st["state"] in ("TRACKING", "HOLD"), st
    last = _wait_run(d, started["run_id"], timeout=60)
    assert last["fault"] is None
    _whole_records(d, started["run_id"])


# --------------------------------------------------------------------------- start-up


def _start_fails(tmp_path, overrides: dict) -> Daemon:
    (tmp_path / "d").mkdir()
    d = Daemon(tmp_path / "d", SIM_CONFIG, overrides)
    try:
        with pytest.raises(AssertionError, match="daemon exited 1"):
            d.start()
        assert "READY=1" not in d.poll_notify()
    finally:
        d.stop()
    return d


@pytest.mark.parametrize("overrides, cause", [
    ({"loop.rate_hz": 500.0, **VIRTUAL}, "sample_time_s"),
    # the rig's HAL on a machine without its driver: the HAL cannot open
    ({"hal.backend": "daqmx", "hal.daqmx": load_raw(REPO_ROOT / "config" / "rig.yaml")
      ["hal"]["daqmx"]}, "control process"),
], ids=["controller-rate", "hal-open"])
def test_control_process_that_cannot_start_fails_the_daemon_before_ready(
        tmp_path, overrides, cause):
    d = _start_fails(tmp_path, overrides)
    lines = [ln for ln in d.log().splitlines() if "[error]" in ln]
    assert len(lines) == 1 and "cannot start" in lines[0] and cause in lines[0], d.log()
    assert "ready" not in d.log()


def test_reset_keeps_the_latch_while_the_new_control_process_starts(make_daemon):
    """The hung-loop watch (0.3 s here) must not kill a control process still starting
    (a Python process takes longer than that to import and tick)."""
    d = make_daemon({**VIRTUAL, "daemon.loop_stall_s": 0.3})
    pid = d.request("status")["control_pid"]
    os.kill(pid, signal.SIGKILL)
    _wait(lambda: d.request("status")["fault"] == "CONTROL_PROCESS_DIED", 10, "no fault")
    for _ in range(2):
        _reset(d)
        time.sleep(1.0)  # well past the stall limit after the reset
        st = d.request("status")
        assert st["fault"] is None and st["control_alive"], (st, d.log())
        os.kill(st["control_pid"], signal.SIGKILL)
        _wait(lambda: d.request("status")["fault"] == "CONTROL_PROCESS_DIED", 10, "no fault")
    assert "killed by the manager" not in d.log()
