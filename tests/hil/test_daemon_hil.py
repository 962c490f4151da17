"""The daemon end to end: a subprocess on the simulated HAL, driven only through the CLI.

Where real time is not the point the daemon runs the twin in the control process on the
virtual clock, paced at ``VIRTUAL`` x real time (``loop.virtual_speed``); ``sim-fault``
reaches that twin through the loop's mailbox and ``status`` shows its valve. The twin runs
in its own process in real time (``hal.sim.clock: realtime``) where the test needs what
only that gives: a rig that outlives the control process.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pam_rt.ipc import DaemonError
from pam_rt.runtime import recorder as rec
from tests.helpers import VIRTUAL, wait_until

SAFE_V = 4.7  # calibration/valve.yaml safe_voltage_V
TRACKING, HOLD, IDLE = 2, 1, 0
#: The twin in its own process in real time (config/sim.yaml), at a coarser inner step
#: so that it keeps time on a loaded 2-core machine. These tests are about faults,
#: signals and the safe output, not the overrun budget (tests of the control loop check
#: that): a budget the test runs cannot use up, so that a machine busy with other
#: real-time loops ends them only the way each test expects. Its stalls (tens of ms
#: under load) would be STALE_INPUT faults at the default 20 ms window; these tests are
#: not about them (tests/hil/test_plant_faults_hil.py is).
REALTIME = {"daemon.twin_substep_us": 500.0, "safety.stale_input_s": 0.25,
            "loop.overrun_budget": 100000}
#: Attempts to get a trajectory going when the twin process glitches (see _start_tracking).
TWIN_ATTEMPTS = 3

#: ~3.5 s: lead-in from the resting joint to 0.3 rad, a climb to 0.6 rad, dwells.
SHORT = """\
name: hiltest
kind: steps
start: 0.3
dwell_s: 1.5
transition_s: 1.0
steps:
  - angle: 0.5
"""
#: Long enough to be interrupted.
LONG = """\
name: hillong
kind: steps
start: 0.3
dwell_s: 3.0
transition_s: 1.5
steps:
  - angle: 0.8
  - angle: 0.4
"""
#: 31.5 s, ~8 s of wall time at VIRTUAL_SPEED: it runs on while a loaded machine takes
#: seconds per CLI call, and then to its end.
TRACKED = LONG.replace("name: hillong", "name: hiltracked").replace("dwell_s: 3.0",
                                                                     "dwell_s: 9.0")
#: Minutes long: stopped, aborted or killed by the tests, never waited for; on the
#: virtual clock it is still running when a slow CLI call lands.
ENDLESS = LONG.replace("name: hillong", "name: hilendless").replace("dwell_s: 3.0",
                                                                     "dwell_s: 100.0")


def _twin_valve(st: dict) -> float:
    return st["twin"]["u_applied_V"]


def _status_lines(d) -> int:
    return sum(m.startswith("STATUS=") for m in d.messages)


def _wait_elapsed(d, seconds: float, timeout: float = 30.0) -> dict:
    """Until the running trajectory is ``seconds`` (loop time) in."""
    t0 = time.monotonic()
    while True:
        st = d.request("status")
        if st["state"] == "TRACKING" and (st["traj_elapsed_s"] or 0.0) >= seconds:
            return st
        assert time.monotonic() - t0 < timeout, st
        time.sleep(0.05)


def _reset(d) -> dict:
    """``pam-rt reset``, then wait until the loop measures an angle again."""
    d.cli("reset")
    return wait_until(lambda: (s := d.request("status"))["theta_meas_rad"] is not None and s,
                      "the loop to measure an angle again")


def _start_tracking(d, path: str, seconds: float) -> dict:
    """Start ``path`` and wait until it is ``seconds`` in; the ``start`` answer.

    On a loaded machine the real-time twin process can stall for longer than the loop's
    staleness limit (TWIN_STALE_S), which the loop rightly reports as a HAL FAULT. That is not
    what these tests are about: reset and try again (a few times, then fail).
    """
    for _ in range(TWIN_ATTEMPTS):
        _, started = d.cli("start", path)
        t0 = time.monotonic()
        while True:
            st = d.request("status")
            if st["state"] == "TRACKING" and (st["traj_elapsed_s"] or 0.0) >= seconds:
                return started
            if st["state"] == "FAULT":
                assert st["fault"] in ("HAL", "STALE_INPUT"), st
                break
            assert time.monotonic() - t0 < 30, st
            time.sleep(0.05)
        _wait_run(d, started["run_id"])
        _reset(d)
    raise AssertionError(f"the twin process glitched {TWIN_ATTEMPTS} times:\n{d.log()}")


def _wait_run(d, rid: str, timeout: float = 30.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        last = d.request("status")["last_run"]
        if last and last["id"] == rid:
            return last
        time.sleep(0.1)
    raise AssertionError(f"run {rid} did not end:\n{d.log()}")


@pytest.mark.slow
def test_track_record_export_with_noisy_clients(make_daemon, traj, tmp_path):
    """A trajectory runs to its end and is recorded tick by tick; garbage, oversized
    requests and a second client hammering status do not disturb it."""
    d = make_daemon(VIRTUAL)
    path = traj(TRACKED)
    st0 = d.status(process=True)  # the CLI as a program (elsewhere: in this process)
    assert st0["state"] == "IDLE" and st0["clock"] == "virtual"
    # the loop's clock never skips a slot: a loaded host costs only wall time
    assert st0["missed_slots"] == 0 and st0["largest_gap_s"] == pytest.approx(0.001)
    assert st0["twin"]["in_process"] and st0["twin"]["u_applied_V"] == pytest.approx(SAFE_V)
    assert "READY=1" in d.poll_notify()

    result = {}
    t = threading.Thread(target=lambda: result.update(zip(
        ("rc", "out"), d.cli("start", path, "--wait", check=False, process=True), strict=True)))
    t.start()
    _wait_elapsed(d, 0.2)
    # (in-process requests here: they land while the run goes on, however loaded the
    # machine; a CLI process may take seconds to start)
    with pytest.raises(DaemonError) as busy:  # the daemon takes trajectory text, never a path
        d.request("start", trajectory=Path(path).read_text(encoding="utf-8"))
    assert busy.value.code == "BUSY"
    # a malformed line, a non-object, an unknown command and an oversized line
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(d.socket))
    s.sendall(b"garbage\n[1]\n" + json.dumps({"id": 1, "cmd": "explode"}).encode() + b"\n")
    s.settimeout(30)
    answers = b""
    while answers.count(b"\n") < 3:
        answers += s.recv(65536)
    codes = [json.loads(x)["error"]["code"] for x in answers.splitlines()]
    assert codes == ["BAD_REQUEST", "BAD_REQUEST", "UNKNOWN_COMMAND"]
    s.sendall(b"x" * 200_000 + b"\n")
    assert b"TOO_LARGE" in s.recv(65536)
    s.close()
    # a concurrent client polling sees the run going on
    wait_until(lambda: d.request("status")["state"] == "TRACKING",
               "a status poll to see TRACKING")
    t.join(60)
    assert result["rc"] == 0, result
    end = result["out"]["end"]
    assert end["end_state"] == "HOLD" and end["fault"] is None

    _, runs = d.cli("runs")
    (run,) = runs["runs"]
    header, data = rec.load_run(d.state_dir, run["id"])
    assert header["complete"] and header["trajectory"]["yaml"] == TRACKED
    assert header["ring_overflows"] == 0
    ticks = data["tick"]
    assert np.all(np.diff(ticks) == 1), "every tick recorded"
    tr = data[data["state"] == TRACKING]
    dur = header["trajectory"]["duration_s"]
    assert abs(len(tr) / 1000.0 - dur) < 0.05
    # tracks: small error at the end of each dwell, bounded during transitions
    e = tr["theta"] - tr["r"]
    assert np.max(np.abs(e)) < 0.3
    assert np.mean(np.abs(e[-200:])) < 0.03
    assert abs(tr["theta"][-1] - 0.4) < 0.05
    # export and plot through the CLI
    _, ex = d.cli("export", run["id"], "--format", "npz", "--out", str(tmp_path / "x.npz"))
    z = np.load(ex["path"])
    assert np.array_equal(z["tick"], ticks)
    _, pl = d.cli("plot", "last", "--out", str(tmp_path / "x.png"))
    assert Path(pl["path"]).stat().st_size > 10_000


@pytest.mark.slow
def test_stop_and_abort_end_at_safe_output(make_daemon, traj):
    d = make_daemon(VIRTUAL)
    path = traj(ENDLESS)
    _, started = d.cli("start", path)
    _wait_elapsed(d, 2.0)
    d.cli("stop")
    end = _wait_run(d, started["run_id"])
    assert end["end_state"] == "IDLE"
    assert d.status()["state"] == "IDLE"
    _, data = rec.load_run(d.state_dir, started["run_id"])
    states = data["state"]
    assert 3 in set(states.tolist())  # STOPPING ramped down and vented
    assert np.all(np.diff(data["tick"]) == 1)
    assert np.all(data["u"][states == IDLE] == SAFE_V)
    assert data["theta"][-1] < 0.2  # came down

    d.cli("hold")
    _, started = d.cli("start", path)
    _wait_elapsed(d, 1.5)
    rc, _ = d.cli("abort")
    assert d.status()["state"] == "IDLE"  # acknowledged only once the loop took it
    end = _wait_run(d, started["run_id"])
    assert end["end_state"] == "IDLE"
    _, data = rec.load_run(d.state_dir, started["run_id"])
    first_idle = int(np.flatnonzero(data["state"] == IDLE)[0])
    assert data["state"][first_idle - 1] == TRACKING  # immediate: no ramp
    assert np.all(data["u"][first_idle:] == SAFE_V)

    # hold ANGLE ramps there and holds it closed-loop; reset-timing zeroes the maxima
    d.cli("hold", "0.5")
    t0 = time.monotonic()
    while abs((st := d.request("status"))["theta_meas_rad"] - 0.5) > 0.03:
        assert st["state"] == "HOLD" and time.monotonic() - t0 < 15, st
        time.sleep(0.1)
    before = st["timing_us"]["exec"]["max"]
    d.cli("reset-timing")  # acknowledged once the loop took it
    tick = d.request("status")["tick"]
    # a status published after the reset (the loop refreshes it every few ticks)
    after = wait_until(lambda: (s := d.request("status"))["tick"] > tick and s,
                       "a newer status")
    assert after["timing_us"]["exec"]["max"] <= before
    rc, out = d.cli("hold", "3.0", check=False)  # outside the soft limits: refused
    assert rc == 1 and "NOT_ALLOWED" in out["error"] and d.status()["state"] == "HOLD"


@pytest.mark.slow
def test_sensor_and_limit_faults_latch_with_safe_output(make_daemon, traj):
    d = make_daemon(VIRTUAL)
    path = traj(ENDLESS)
    cases = [
        (("open_wire_angle",), "SENSOR_ANGLE"),           # 10 V: outside the plausible window
        (("open_wire_angle", "volts=4.75"), "ANGLE_LIMIT"),  # a plausible 1.64 rad: too high
        (("open_wire_pressure", "volts=3.4"), "PRESSURE_LIMIT"),  # reads 6 bar
    ]
    for fault_args, expect in cases:
        started = _start_tracking(d, path, 1.0)
        d.cli("sim-fault", *fault_args)
        end = _wait_run(d, started["run_id"])
        assert end["end_state"] == "FAULT" and end["fault"] == expect, (end, d.log())
        st = d.status()
        assert st["state"] == "FAULT" and st["fault"] == expect
        assert abs(_twin_valve(st) - SAFE_V) < 1e-9
        _, data = rec.load_run(d.state_dir, started["run_id"])
        assert data["state"][-1] == 4 and abs(data["u"][-1] - SAFE_V) < 1e-9
        # latched: a new start is refused and changes nothing
        rc, out = d.cli("start", path, check=False)
        assert rc == 1 and "FAULTED" in out["error"]
        d.cli("sim-fault", "clear")
        assert _reset(d)["fault"] != expect


@pytest.mark.slow
def test_sigterm_mid_trajectory_exits_0_with_safe_output(make_daemon, traj):
    d = make_daemon(VIRTUAL)
    started = _start_tracking(d, traj(ENDLESS), 1.0)
    d.proc.send_signal(signal.SIGTERM)
    assert d.proc.wait(20) == 0, d.log()
    assert "STOPPING=1" in d.poll_notify()
    header, data = rec.load_run(d.state_dir, started["run_id"])
    assert header["complete"] and header["final_valve_V"] == pytest.approx(SAFE_V)
    assert np.all(np.diff(data["tick"]) == 1)
    assert not d.socket.exists()
    assert not [n for n in os.listdir("/dev/shm") if n.startswith(d.prefix)]


@pytest.mark.slow
def test_sigkill_of_control_process_manager_takes_over(make_daemon, traj):
    d = make_daemon(REALTIME)
    started = _start_tracking(d, traj(ENDLESS), 1.0)
    st = d.status()
    assert _twin_valve(st) != SAFE_V, st
    started_pid = st["control_pid"]
    os.kill(started_pid, signal.SIGKILL)
    st = wait_until(lambda: (s := d.request("status"))["state"] == "FAULT" and s, "the FAULT")
    assert st["fault"] == "CONTROL_PROCESS_DIED" and not st["control_alive"]
    assert st["twin"]["u_cmd_V"] == pytest.approx(SAFE_V)
    wait_until(lambda: _twin_valve(d.request("status")) == pytest.approx(SAFE_V),
               "the twin's valve to apply the safe voltage")
    assert "CONTROL_PROCESS_DIED" in d.log()
    # the watchdog is fed only while the loop ticks: systemd would restart the service
    fed = d.poll_notify().count("WATCHDOG=1")
    assert fed >= 1
    # WATCHDOG_USEC = 2 s: once the daemon has sent three more STATUS= lines (one every
    # notify_status_interval_s = 1 s), at least two keep-alives would have been due
    n_status = _status_lines(d)
    wait_until(lambda: _status_lines(d) >= n_status + 3, "three more STATUS= lines")
    assert d.poll_notify().count("WATCHDOG=1") == fed
    assert "STATUS=FAULT CONTROL_PROCESS_DIED" in d.poll_notify()
    end = _wait_run(d, started["run_id"])
    assert end["end_state"] == "FAULT"
    rc, out = d.cli("hold", check=False)
    assert rc == 1 and "FAULTED" in out["error"]
    d.cli("reset")
    st = d.status()
    assert st["control_alive"] and st["fault"] != "CONTROL_PROCESS_DIED"
    assert st["control_pid"] != started_pid


def test_recording_survives_sigkill_of_the_whole_daemon(make_daemon, traj):
    d = make_daemon(VIRTUAL)
    _, started = d.cli("start", traj(ENDLESS))
    _wait_elapsed(d, 3.0)
    # ticks the recorder has appended (raw, unbuffered) by now: two seconds' worth
    written = wait_until(lambda: (n := d.request("status")["run"]["n_ticks"]) >= 2000 and n,
                         "2000 recorded ticks")
    os.killpg(d.proc.pid, signal.SIGKILL)
    d.proc.wait()
    header, data = rec.load_run(d.state_dir, started["run_id"])
    assert header["complete"] is False
    assert np.all(np.diff(data["tick"]) == 1)
    assert data["state"][0] == TRACKING
    # the spec allows losing the last second; raw unbuffered appends lose only what was
    # still in the ring (the last drain interval): every tick appended before the kill
    # is on disk
    assert len(data) >= written, (len(data), written)
