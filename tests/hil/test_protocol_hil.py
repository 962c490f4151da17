"""The real daemon (control process on the simulated rig, realtime twin process) against a
hostile client: a named path is refused without being opened, ``abort`` answers within
1 s with 100 idle connections held and the valve ends at its safe voltage, and under a
bounded protocol fuzz every reply is one JSON object with a known code, the daemon stays
up and the loop keeps ticking at its period."""

from __future__ import annotations

import json
import os
import socket
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pam_rt.ipc import ERROR_CODES, Client, DaemonError
from tests.conftest import Daemon
from tests.hil.test_daemon_hil import REALTIME
from tests.paths import SIM_CONFIG

pytestmark = pytest.mark.slow

SAFE_V = 4.7  # calibration/valve.yaml safe_voltage_V


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    # the real-time twin as in test_daemon_hil (REALTIME): the fuzz must not disturb the
    # loop; a twin stall of a loaded host (a STALE_INPUT fault at the 20 ms default) is
    # not what this tests
    d = Daemon(tmp_path_factory.mktemp("proto_hil"), SIM_CONFIG,
               {**REALTIME, "daemon.client_request_s": 2.0, "daemon.max_clients": 16}).start()
    yield d
    d.stop()


def _ticks(d: Daemon) -> int:
    with Client(d.socket, timeout_s=10) as c:
        t1 = c.request("status")["tick"]
        t0 = time.monotonic()
        while (t2 := c.request("status")["tick"]) == t1:
            assert time.monotonic() - t0 < 5, "the loop stopped ticking"
            time.sleep(0.01)
    return t2


def test_path_is_refused_without_opening_it(daemon, tmp_path):
    fifo = tmp_path / "trap.fifo"
    os.mkfifo(fifo)
    os.chmod(fifo, 0o666)
    for path in (str(fifo), "/etc/shadow", "/dev/zero"):
        with Client(daemon.socket, timeout_s=5) as c, pytest.raises(DaemonError) as e:
            c.request("start", path=path)
        assert e.value.code == "PATH_REFUSED"
    with pytest.raises(OSError) as e:  # no reader ever opened it
        os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
    assert e.value.errno == 6  # ENXIO
    _ticks(daemon)


def test_abort_within_1s_with_100_idle_connections_and_valve_safe(daemon):
    with Client(daemon.socket, timeout_s=10) as c:
        c.request("hold")  # the valve leaves its safe voltage
        daemon.wait_state("HOLD")
    idle = []
    for _ in range(100):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(daemon.socket))
        idle.append(s)
    try:
        time.sleep(0.3)
        t0 = time.monotonic()
        with Client(daemon.socket, timeout_s=5) as c:
            c.request("abort")
        assert time.monotonic() - t0 < 1.0
        st_ = daemon.wait_state("IDLE", timeout=5)
    finally:
        for s in idle:
            s.close()
    assert st_["twin"]["u_applied_V"] == pytest.approx(SAFE_V, abs=1e-6)
    info = [x for x in daemon.log().splitlines() if "connected" in x and "[debug]" not in x]
    assert not info, info[:3]


_value = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                               max_size=3),
    max_leaves=10,
)
_VERBS = ["status", "start", "hold", "export", "sim-fault", "runs", "reset-timing", "x"]
_KEYS = ["trajectory", "path", "angle_rad", "run", "format", "name", "params", "source"]


@st.composite
def _line(draw) -> bytes:
    kind = draw(st.integers(0, 2))
    if kind == 0:
        return draw(st.binary(min_size=1, max_size=200)).replace(b"\n", b"x")
    if kind == 1:
        return draw(st.sampled_from([b"[", b'{"a":', b"{"])) * draw(st.integers(1, 3000))
    req = {"id": draw(st.integers(-3, 3)), "cmd": draw(st.sampled_from(_VERBS)),
           "args": draw(st.dictionaries(st.sampled_from(_KEYS), _value, max_size=3))}
    return json.dumps(req).encode()


@settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
@given(line=_line())
def test_fuzz_replies_are_named_and_the_loop_keeps_ticking(daemon, line):
    with Client(daemon.socket, timeout_s=10) as c:
        if not line.strip():
            return
        resp = c.roundtrip(line + b"\n")
        assert set(resp) >= {"id", "ok"}
        if not resp["ok"]:
            assert resp["error"]["code"] in ERROR_CODES
            assert resp["error"]["code"] != "INTERNAL", resp


def test_after_the_fuzz_daemon_up_loop_at_its_period(daemon):
    assert daemon.proc.poll() is None
    _ticks(daemon)
    with Client(daemon.socket, timeout_s=10) as c:
        c.request("abort")
        st_ = c.request("status")
    assert st_["state"] in ("IDLE", "HOLD") and st_["fault"] in (None, "", "NONE")
    period = st_["timing_us"]["period"]
    assert period["p50"] == pytest.approx(1e6 / st_["rate_hz"], rel=0.1), period  # us
    log = daemon.log()
    assert "Traceback" not in log and "internal error" not in log
