"""The client commands against a real daemon (virtual clock): Ctrl-C (SIGINT to the
client process) on ``start --wait`` stops the run, a second one or ``--detach`` leaves it
running; ``status --watch`` ends cleanly on Ctrl-C, and its ``--json`` stream is one
object per line; command replies are structured; the daemon logs to its state dir."""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import time

import pytest

from tests.helpers import VIRTUAL, steps_yaml, wait_until

#: Minutes long: always interrupted.
ENDLESS = steps_yaml("uxendless", start=0.3, angles=[0.6], dwell_s=100.0, transition_s=1.5)


def _ctrl_c_reaches_it() -> None:
    """In the client (before exec): SIGINT at its default, as a shell in a terminal starts
    a command, so that Python turns it into KeyboardInterrupt. pytest started in the
    background (``cmd &`` in a script) has SIGINT ignored, and a child would inherit that
    (Python keeps an ignored SIGINT ignored: Ctrl-C would do nothing)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _client(d, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pam_rt.cli", *args, "--socket",
                             str(d.socket)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, COLUMNS="80",
                                                PYTHONFAULTHANDLER="1"),
                            preexec_fn=_ctrl_c_reaches_it)


def _tracking(d, since: float = 0.2) -> dict:
    return wait_until(lambda: (s := d.request("status"))["state"] == "TRACKING"
                      and (s["traj_elapsed_s"] or 0) >= since and s, "the run to track")


def _finish(p: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        # where it hangs: SIGABRT makes faulthandler print every thread's stack
        p.send_signal(signal.SIGABRT)
        out, err = p.communicate(timeout=60)
        raise AssertionError(f"the client did not end; its stacks:\n{err[-4000:]}") from None
    return p.returncode, out, err


@pytest.mark.slow
def test_ctrl_c_on_start_wait_stops_the_run_and_a_second_one_detaches(make_daemon, traj):
    d = make_daemon(VIRTUAL)
    path = traj(ENDLESS)
    # one Ctrl-C: the run is soft-stopped (STOPPING, then IDLE) and the client says so
    p = _client(d, "start", path, "--wait", "--json")
    _tracking(d)
    p.send_signal(signal.SIGINT)
    wait_until(lambda: d.request("status")["state"] in ("STOPPING", "IDLE"),
               "the run to stop on Ctrl-C")
    rc, out, err = _finish(p)
    assert rc == 130, (out, err)
    res = json.loads(out)
    assert res["interrupted"] == "stopped" and res["end"]["id"] == res["run_id"]
    assert res["end"]["end_state"] == "IDLE", res
    assert "Ctrl-C: stopping (TRACKING -> STOPPING)" in err and "Traceback" not in err
    assert d.request("status")["state"] == "IDLE"

    # two Ctrl-C: the first stops, the second leaves it as it is (here: STOPPING)
    p = _client(d, "start", path, "--wait")
    _tracking(d)
    p.send_signal(signal.SIGINT)
    wait_until(lambda: d.request("status")["state"] == "STOPPING", "STOPPING")
    p.send_signal(signal.SIGINT)
    rc, out, err = _finish(p)
    assert rc == 130 and "detached: run" in err and "goes on in the daemon" in err, err
    wait_until(lambda: d.request("status")["state"] == "IDLE", "the stop to end")

    # --detach: Ctrl-C leaves the run TRACKING
    p = _client(d, "start", path, "--wait", "--detach")
    _tracking(d)
    p.send_signal(signal.SIGINT)
    rc, out, err = _finish(p)
    assert rc == 130 and "detached: run" in err and "`pam-rt stop` stops it" in err, err
    assert d.request("status")["state"] == "TRACKING"
    _, stop = d.cli("stop")
    assert (stop["verb"], stop["state_before"], stop["state"], stop["changed"]) == \
        ("stop", "TRACKING", "STOPPING", True)


@pytest.mark.slow
def test_watch_ends_cleanly_on_ctrl_c_and_its_json_is_ndjson(make_daemon):
    d = make_daemon(VIRTUAL)
    p = _client(d, "status", "--watch", "--json")
    lines = [p.stdout.readline() for _ in range(3)]  # the stream runs
    p.send_signal(signal.SIGINT)
    rc, out, err = _finish(p)
    assert rc == 130 and err.strip() == "interrupted" and "Traceback" not in err, err
    objs = [json.loads(ln) for ln in lines + out.splitlines() if ln.strip()]
    assert len(objs) >= 3 and all(o["state"] == "IDLE" for o in objs)
    assert all("theta_meas_rad" in o and "traj_elapsed_s" in o for o in objs)

    # the live view in a terminal (a pty): Ctrl-C ends it with one line, no traceback
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "pam_rt.cli", "status", "--watch",
                          "--socket", str(d.socket)], stdout=slave, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ, COLUMNS="80", TERM="xterm"),
                         preexec_fn=_ctrl_c_reaches_it)
    os.close(slave)
    seen = b""
    deadline = time.monotonic() + 60
    while b"loop timing" not in seen:  # the dashboard is drawn
        assert time.monotonic() < deadline and p.poll() is None, seen
        if select.select([master], [], [], 0.5)[0]:
            seen += os.read(master, 65536)
    p.send_signal(signal.SIGINT)
    while p.poll() is None and time.monotonic() < deadline:  # drain: it must not block
        if select.select([master], [], [], 0.2)[0]:
            try:
                os.read(master, 65536)
            except OSError:
                break
    err = p.stderr.read()
    assert p.wait(60) == 130 and err.strip() == "interrupted", err
    os.close(master)


@pytest.mark.slow
def test_replies_are_structured_and_the_daemon_logs_to_its_state_dir(make_daemon):
    d = make_daemon(VIRTUAL)
    _, idle_stop = d.cli("stop")
    assert idle_stop["state_before"] == idle_stop["state"] == "IDLE"
    assert idle_stop["changed"] is False
    _, hold = d.cli("hold", "0.5")
    assert (hold["state_before"], hold["state"], hold["changed"], hold["target_rad"]) == \
        ("IDLE", "HOLD", True, 0.5)
    _, stop = d.cli("stop")
    assert (stop["state_before"], stop["state"], stop["target_rad"]) == \
        ("HOLD", "STOPPING", d_min_angle(d))
    # the human line is worded from the same reply
    p = subprocess.run([sys.executable, "-m", "pam_rt.cli", "abort", "--socket",
                        str(d.socket)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "(STOPPING -> IDLE)" in p.stdout or "nothing to abort: IDLE" in p.stdout, p.stdout
    # not under systemd: the log file in the state dir, read by pam-rt logs
    log = d.state_dir / "daemon.log"
    assert "ready: socket" in log.read_text()
    p = subprocess.run([sys.executable, "-m", "pam_rt.cli", "logs", "-n", "50",
                        "--state-dir", str(d.state_dir)], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0 and "ready: socket" in p.stdout
    assert "connected" not in log.read_text()  # no line per client connection


def d_min_angle(d) -> float:
    """The lower soft limit of the daemon's configuration (where a soft stop ramps to)."""
    from pam_rt.settings import load_settings

    return load_settings(d.config).safety.angle_min_rad
