"""The manager against a stand-in control process (tests/unit/test_daemon_fakeloop.py):
requests, validation before the loop, run segmentation, supervision, shutdown."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pytest

from pam_rt.ipc import Client, DaemonError
from pam_rt.runtime import recorder as rec
from tests.helpers import (
    DAEMON_POLL_S,
    READY_TIMEOUT_S,
    START_TIMEOUT_S,
    daemon_serving,
    unlink_shm,
    wait_until,
)
from tests.helpers import required_config_yaml as _required

FAKE = Path(__file__).with_name("test_daemon_fakeloop.py")
#: The run header's keys and fixed fields (tests/unit/test_manager_runs.py checks it whole).
GOLDEN_HEADER = Path(__file__).parents[1] / "golden" / "run_header.json"

_TRAJ = textwrap.dedent("""\
    name: short
    kind: steps
    start: 0.2
    dwell_s: 1.0
    transition_s: 0.5
    steps:
      - angle: 0.4
""")
#: Minutes long at the stand-in's speed: still running when the test stops, kills or
#: signals it, however loaded the machine.
_ENDLESS = _TRAJ.replace("dwell_s: 1.0", "dwell_s: 120.0")

_RUNNER = """
import sys
from pam_rt.manager import Manager
from pam_rt.settings import load_settings
cfg, sock, state, prefix, fake = sys.argv[1:6]
m = Manager(cfg, load_settings(cfg), socket_path=sock, state_dir=state, shm_prefix=prefix,
            control_argv=[sys.executable, fake, "--shm-prefix", prefix, "--speed", "5"])
sys.exit(m.run())
"""


def _start_daemon(tmp: Path, prefix: str):
    """The manager (a subprocess) on the stand-in loop, serving; its process with
    ``sock``, ``state_dir`` and ``prefix``. Stop it with :func:`_stop_daemon`."""
    cfg = tmp / "cfg.yaml"
    cfg.write_text(_required() + textwrap.dedent(f"""\
        hal:
          backend: sim
          sim: {{clock: virtual}}
        daemon:
          run_tail_s: 0.05
          start_timeout_s: {START_TIMEOUT_S}
    """))
    sock = tmp / "d.sock"
    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, str(cfg), str(sock),
                             str(tmp / "state"), prefix, str(FAKE)],
                            stderr=subprocess.PIPE, text=True)

    def up() -> bool:
        assert proc.poll() is None, proc.stderr.read()
        return daemon_serving(sock)

    wait_until(up, "the daemon's first tick", READY_TIMEOUT_S, poll_s=DAEMON_POLL_S)
    proc.sock, proc.state_dir, proc.prefix = sock, tmp / "state", prefix
    return proc


def _stop_daemon(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)


@pytest.fixture
def daemon(tmp_path, shm_prefix):
    proc = _start_daemon(tmp_path, shm_prefix)
    yield proc
    _stop_daemon(proc)


@pytest.fixture(scope="module")
def idle_daemon(tmp_path_factory):
    """One daemon for the tests that must leave it idle with no run recorded (each checks
    that it did): a start-up per request would cost a second of CPU each."""
    prefix = f"pamt{os.getpid()}_{uuid.uuid4().hex[:8]}"
    proc = _start_daemon(tmp_path_factory.mktemp("idle"), prefix)
    yield proc
    _stop_daemon(proc)
    unlink_shm(prefix)


def _wait_run_end(c, rid):
    def ended():
        last = c.request("status")["last_run"]
        return last if last and last["id"] == rid else None

    return wait_until(ended, f"run {rid} to end")


def _wait_recording(c) -> None:
    """Until the running run has ticks on record."""
    wait_until(lambda: ((c.request("status")["run"] or {}).get("n_ticks") or 0) > 0,
               "the run's first recorded ticks")


def test_trajectory_run_recorded_and_segmented(daemon):
    with Client(daemon.sock) as c:
        assert c.request("status")["state"] == "IDLE"
        c.request("hold")
        res = c.request("start", trajectory=_TRAJ, source="short.yaml")
        with pytest.raises(DaemonError) as e:  # a second start while tracking
            c.request("start", trajectory=_TRAJ)
        assert e.value.code == "BUSY"
        last = _wait_run_end(c, res["run_id"])
        assert last["end_state"] == "HOLD" and last["fault"] is None
        runs = c.request("runs")["runs"]
    header, data = rec.load_run(daemon.state_dir, res["run_id"])
    assert header["complete"] and header["trajectory"]["name"] == "short"
    assert header["trajectory"]["yaml"] == _TRAJ and header["rate_hz"] == 1000.0
    assert header["units"]["theta"] == "rad" and header["settings"]["hash"].startswith("sha256:")
    golden = json.loads(GOLDEN_HEADER.read_text())  # the daemon writes the header tested there
    assert sorted(header) == sorted(golden) and header["units"] == golden["units"]
    assert header["states"] == golden["states"] and header["faults"] == golden["faults"]
    assert header["units"]["u_ff"] == "bar gauge"  # the feedforward pressure, not volts
    # every tick, consecutive, starting with the first TRACKING tick, ending with the tail
    assert np.all(np.diff(data["tick"]) == 1)
    assert data["state"][0] == 2 and data["state"][-1] == 1
    n_tracking = int(np.sum(data["state"] == 2))
    assert abs(n_tracking - res["duration_s"] * 1000) <= 2
    assert np.sum(data["state"] == 1) == 50  # run_tail_s 0.05 at 1 kHz
    assert [r["id"] for r in runs] == [res["run_id"]]


@pytest.mark.parametrize(
    "args, code",
    [
        ({"trajectory": "name: x\nkind: steps\nstart: 3.0\ndwell_s: 1\ntransition_s: 1\n"},
         "INVALID_TRAJECTORY"),
        ({"trajectory": "::: not yaml"}, "INVALID_TRAJECTORY"),
        ({"trajectory": "name: x\nkind: steps\nstart: 0.3\ndwell_s: 1\ntransition_s: 0.01\n"},
         "INVALID_TRAJECTORY"),  # the lead-in from 0.1 rad is too fast
        ({}, "BAD_REQUEST"),
        ({"trajectory": 5}, "BAD_REQUEST"),
        ({"trajectory": _TRAJ, "bogus": 1}, "BAD_REQUEST"),
        # the daemon never opens a file a client names (it may run as root)
        ({"path": "/nonexistent/t.yaml"}, "PATH_REFUSED"),
        ({"path": "/etc/shadow"}, "PATH_REFUSED"),
        ({"trajectory": _TRAJ, "path": "/dev/zero"}, "PATH_REFUSED"),
        # degenerate durations and numbers: named errors, not ZeroDivision/Overflow INTERNAL
        ({"trajectory": _TRAJ.replace("transition_s: 0.5", "transition_s: 1.0e-300")},
         "INVALID_TRAJECTORY"),
        ({"trajectory": _TRAJ.replace("dwell_s: 1.0", "dwell_s: 1.0e+308")},
         "INVALID_TRAJECTORY"),
        ({"trajectory": _TRAJ.replace("start: 0.2", "start: " + "9" * 400)},
         "INVALID_TRAJECTORY"),
        ({"trajectory": _TRAJ.replace("start: 0.2", "start: .nan")}, "INVALID_TRAJECTORY"),
        ({"trajectory": _TRAJ, "source": "x" * 5000}, "BAD_REQUEST"),
    ],
)
def test_invalid_start_changes_nothing(idle_daemon, args, code):
    daemon = idle_daemon
    with Client(daemon.sock) as c:
        before = c.request("status")
        with pytest.raises(DaemonError) as e:
            c.request("start", **args)
        assert e.value.code == code, e.value.message
        # the loop has polled its mailbox many times since: a command would have shown
        tick = c.request("status")["tick"]
        wait_until(lambda: c.request("status")["tick"] >= tick + 20, "20 more loop ticks")
        after = c.request("status")
    assert after["state"] == before["state"] == "IDLE"
    assert after["run"] is None and after["last_run"] is None
    assert not (daemon.state_dir / "runs").exists() or not any(
        (daemon.state_dir / "runs").iterdir())


def test_bad_requests(idle_daemon):
    with Client(idle_daemon.sock) as c:
        for cmd, kw, code in [("fly", {}, "UNKNOWN_COMMAND"), ("hold", {"angle_rad": 9.0},
                              "NOT_ALLOWED"), ("hold", {"angle_rad": "up"}, "BAD_REQUEST"),
                              ("stop", {"x": 1}, "BAD_REQUEST"),
                              ("export", {"run": "nope"}, "NOT_FOUND"),
                              ("sim-fault", {"name": "valve_sticky"}, "BAD_REQUEST"),
                              ("sim-fault", {"name": "supply_loss", "params": {"bar": 99}},
                               "BAD_REQUEST"),
                              ("sim-fault", {"name": 3}, "BAD_REQUEST")]:
            with pytest.raises(DaemonError) as e:
                c.request(cmd, **kw)
            assert e.value.code == code, (cmd, e.value.message)
        assert c.request("status")["state"] == "IDLE"


def test_stop_during_run_ends_it(daemon):
    with Client(daemon.sock) as c:
        res = c.request("start", trajectory=_ENDLESS)
        _wait_recording(c)
        c.request("stop")
        last = _wait_run_end(c, res["run_id"])
    assert last["end_state"] == "IDLE"
    _, data = rec.load_run(daemon.state_dir, res["run_id"])
    assert 3 in set(data["state"].tolist())  # STOPPING is part of the run


def test_control_death_latches_fault_and_reset_recovers(daemon):
    with Client(daemon.sock) as c:
        res = c.request("start", trajectory=_ENDLESS)
        pid = c.request("status")["control_pid"]
        os.kill(pid, signal.SIGKILL)
        wait_until(lambda: c.request("status")["state"] == "FAULT", "the FAULT")
        st = c.request("status")
        assert st["fault"] == "CONTROL_PROCESS_DIED" and not st["control_alive"]
        assert "signal 9" in st["fault_reason"]
        assert st["last_run"]["id"] == res["run_id"]
        assert st["last_run"]["end_state"] == "FAULT"
        with pytest.raises(DaemonError) as e:
            c.request("hold")
        assert e.value.code == "FAULTED"
        c.request("reset")
        st = c.request("status")
        assert st["state"] == "IDLE" and st["control_alive"] and st["control_pid"] != pid
    header, _ = rec.load_run(daemon.state_dir, res["run_id"])
    assert header["fault"] == "CONTROL_PROCESS_DIED"


def test_sigterm_exits_0_and_unlinks(daemon):
    with Client(daemon.sock) as c:
        rid = c.request("start", trajectory=_ENDLESS)["run_id"]
        _wait_recording(c)
    daemon.send_signal(signal.SIGTERM)
    assert daemon.wait(10) == 0
    assert not daemon.sock.exists()
    assert not any(p.startswith(daemon.prefix) for p in os.listdir("/dev/shm"))
    header, data = rec.load_run(daemon.state_dir, rid)
    assert header["complete"] and len(data) > 0
    assert json.dumps(header)  # still JSON


def test_shutdown_request(daemon):
    with Client(daemon.sock) as c:
        c.request("shutdown")
    assert daemon.wait(10) == 0


def test_journal_priority_prefix(monkeypatch, capsys):
    from pam_rt.manager import Journal

    monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
    Journal()(3, "control process died")
    monkeypatch.delenv("JOURNAL_STREAM")
    Journal()(4, "hello")
    err = capsys.readouterr().err.splitlines()
    assert err == ["<3>control process died", "pam-rt daemon [warning] hello"]


def _settings(tmp_path, text):
    from pam_rt.settings import load_settings

    cfg = tmp_path / "c.yaml"
    cfg.write_text(_required() + textwrap.dedent(text))
    return cfg, load_settings(cfg)


def test_control_process_failing_at_startup_is_a_clear_exit_1(tmp_path, capsys):
    from pam_rt.manager import Manager

    cpu = max(os.sched_getaffinity(0))
    cfg, st = _settings(tmp_path, f"""\
        hal: {{backend: sim, sim: {{clock: virtual}}}}
        rt: {{cpu: {cpu}}}
        daemon: {{start_timeout_s: 5.0}}
    """)
    prefix = f"pamrt_ut_fail_{os.getpid()}"
    m = Manager(cfg, st, socket_path=tmp_path / "s.sock", state_dir=tmp_path / "st",
                shm_prefix=prefix, control_argv=[sys.executable, "-c", "raise SystemExit(1)"])
    mask = os.sched_getaffinity(0)
    assert m.run() == 1
    assert os.sched_getaffinity(0) == mask  # kept off rt.cpu while running, then restored
    err = capsys.readouterr().err
    assert "exited with code 1 before its loop ticked" in err
    assert not (tmp_path / "s.sock").exists()
    assert not any(p.startswith(prefix) for p in os.listdir("/dev/shm"))


_PUBLISHES_NEVER_TICKS = """
import sys, time
from pam_rt.runtime.shm import ShmSet
shm = ShmSet.attach(sys.argv[1], timeout_s=10)
shm.status.publish()  # a status block, but no tick: its loop never ran
time.sleep(60)
"""


def test_ready_only_once_the_control_loop_has_ticked(tmp_path, capsys):
    """A control process that publishes a status but never ticks is no running loop: the
    daemon fails (exit 1, the cause named) instead of saying it is ready."""
    import threading

    from pam_rt.manager import Manager

    cfg, st = _settings(tmp_path, """\
        hal: {backend: sim, sim: {clock: virtual}}
        daemon: {start_timeout_s: 2.0, shutdown_timeout_s: 1.0}
    """)
    prefix = f"pamrt_ut_notick_{os.getpid()}"
    m = Manager(cfg, st, socket_path=tmp_path / "s.sock", state_dir=tmp_path / "st",
                shm_prefix=prefix,
                control_argv=[sys.executable, "-c", _PUBLISHES_NEVER_TICKS, prefix])
    guard = threading.Timer(15.0, m.ctx.stop.set)  # a daemon that wrongly serves: end it
    guard.start()
    try:
        assert m.run() == 1
    finally:
        guard.cancel()
    err = capsys.readouterr().err
    assert "ready" not in err and "did not tick within 2.0 s" in err, err
    assert not any(p.startswith(prefix) for p in os.listdir("/dev/shm"))


_WAITS_FOR_DEVICE = """
import sys, time
from pam_rt.runtime.shm import ShmSet
from pam_rt.runtime.telemetry import publish_waiting_for_device
shm = ShmSet.attach(sys.argv[1], timeout_s=10)
publish_waiting_for_device(shm.status, "cDAQ1 not found, retrying for 60 s")
time.sleep(60)
"""


def test_status_shows_waiting_for_device_while_the_daemon_starts(tmp_path):
    """While the control process waits for its device the socket already answers:
    `status` shows WAITING_FOR_DEVICE with what it waits for, any other verb is refused
    with STARTING (never NOT_RUNNING, never a hang), and `shutdown` ends the start-up."""
    import threading

    from pam_rt.manager import Manager

    cfg, st = _settings(tmp_path, """\
        hal: {backend: sim, sim: {clock: virtual}}
        daemon: {start_timeout_s: 60.0, shutdown_timeout_s: 2.0}
    """)
    prefix = f"pamrt_ut_wait_{os.getpid()}"
    sock = tmp_path / "s.sock"
    m = Manager(cfg, st, socket_path=sock, state_dir=tmp_path / "st", shm_prefix=prefix,
                control_argv=[sys.executable, "-c", _WAITS_FOR_DEVICE, prefix])
    seen: dict = {}

    def client() -> None:  # the manager runs in the main thread (its signal handlers)
        try:
            wait_until(sock.exists, "the socket", 30)
            with Client(sock) as c:
                seen["status"] = wait_until(
                    lambda: (s := c.request("status"))["state"] == "WAITING_FOR_DEVICE" and s,
                    "WAITING_FOR_DEVICE", 30)
                try:
                    c.request("hold")
                except DaemonError as exc:
                    seen["hold"] = exc
                c.request("shutdown")
        except BaseException as exc:  # noqa: BLE001 - reported by the assertions below
            seen["error"] = exc
            m.ctx.stop.set()

    th = threading.Thread(target=client, daemon=True)
    guard = threading.Timer(90.0, m.ctx.stop.set)  # a test that goes wrong still ends
    th.start()
    guard.start()
    try:
        rc = m.run()
    finally:
        guard.cancel()
        th.join(10)
    assert "error" not in seen, seen
    assert "cDAQ1 not found" in seen["status"]["fault_reason"]
    assert seen["hold"].code == "STARTING" and "WAITING_FOR_DEVICE" in seen["hold"].message
    assert rc == 0
    assert not any(p.startswith(prefix) for p in os.listdir("/dev/shm"))


def test_rig_fallback_uses_a_fresh_daqmx_output_task(tmp_path, monkeypatch):
    import pam_rt.hal.daqmx as daqmx
    from pam_rt.manager import Manager

    calls = []
    monkeypatch.setattr(daqmx, "open_safe_output", lambda s, v: calls.append((s, v)))
    cfg, st = _settings(tmp_path, "hal: {backend: daqmx, daqmx: {}}\n")
    m = Manager(cfg, st, socket_path=tmp_path / "s.sock", state_dir=tmp_path / "st")
    ok, what = m.children.safe_output_fallback()
    assert ok and "fallback DAQmx" in what
    (settings, valve), = calls
    assert settings is st.hal.daqmx and valve.safe_voltage_V == 4.7

    def boom(s, v):
        raise daqmx.HalError("device gone", -201003)

    monkeypatch.setattr(daqmx, "open_safe_output", boom)
    ok, what = m.children.safe_output_fallback()
    assert not ok and "device gone" in what


def test_children_stop_when_the_manager_is_killed(daemon):
    with Client(daemon.sock) as c:
        pid = c.request("status")["control_pid"]
    daemon.kill()  # SIGKILL: no clean-up in the manager at all
    daemon.wait(30)

    def gone() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:
            return os.waitpid(pid, os.WNOHANG)[0] == pid
        except ChildProcessError:
            return False

    # the parent-death signal makes the loop exit (on the rig: safe output)
    wait_until(gone, "the control process to exit after its manager")
    for name in os.listdir("/dev/shm"):  # what the manager could not unlink
        if name.startswith(daemon.prefix):
            os.unlink(f"/dev/shm/{name}")


def test_hung_control_process_is_killed_and_replaced_by_the_manager(daemon):
    with Client(daemon.sock) as c:
        pid = c.request("status")["control_pid"]
        os.kill(pid, signal.SIGSTOP)  # alive but no longer ticking
        st = wait_until(lambda: (s := c.request("status"))["state"] == "FAULT" and s,
                        "the manager to declare the loop hung")
        assert st["fault"] == "CONTROL_PROCESS_DIED" and "hung" in st["fault_reason"]
        assert not st["control_alive"]
        c.request("reset")
        assert c.request("status")["control_alive"]


def test_signal_handler_takes_no_lock(tmp_path):
    """SIGTERM lands in the main thread, possibly while it holds the stop Event's lock
    inside ``Event.wait``; a handler that calls ``Event.set`` then deadlocks the daemon
    (seen once in CI: SIGTERM, and the daemon never exited)."""
    import threading

    from pam_rt.manager import Manager

    cfg, st = _settings(tmp_path, "hal: {backend: sim, sim: {clock: virtual}}\n")
    m = Manager(cfg, st, socket_path=tmp_path / "s.sock", state_dir=tmp_path / "st",
                shm_prefix=f"pamrt_ut_sig_{os.getpid()}")
    done = threading.Event()

    def in_handler_with_lock_held():
        with m.ctx.stop._cond:  # what Event.wait holds between its bytecodes
            m._on_signal(signal.SIGTERM, None)
        done.set()

    threading.Thread(target=in_handler_with_lock_held, daemon=True).start()
    assert done.wait(2.0), "the signal handler blocked on the Event's lock"
    assert m._stopping()
