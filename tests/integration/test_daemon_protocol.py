"""The real manager (stand-in control process, tests/*/test_daemon_fakeloop.py) against a
hostile client: a named path is refused without being opened, every malformed request
gets one JSON error reply with a named code, idle clients can't lock out ``abort``, and
under protocol fuzzing the daemon stays up and the loop keeps ticking."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pam_rt.ipc import ERROR_CODES, Client, DaemonError
from tests.helpers import (
    DAEMON_POLL_S,
    READY_TIMEOUT_S,
    START_TIMEOUT_S,
    daemon_serving,
    required_config_yaml,
)

FAKE = next(Path(__file__).parents[1].rglob("test_daemon_fakeloop.py"))

_RUNNER = """
import sys
from pam_rt.manager import Manager
from pam_rt.settings import load_settings
cfg, sock, state, prefix, fake = sys.argv[1:6]
m = Manager(cfg, load_settings(cfg), socket_path=sock, state_dir=state, shm_prefix=prefix,
            control_argv=[sys.executable, fake, "--shm-prefix", prefix, "--speed", "5"])
sys.exit(m.run())
"""

TRAJ = textwrap.dedent("""\
    name: short
    kind: steps
    start: 0.2
    dwell_s: 0.2
    transition_s: 0.5
    steps:
      - angle: 0.4
""")


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("proto")
    cfg = tmp / "cfg.yaml"
    cfg.write_text(required_config_yaml() + textwrap.dedent(f"""\
        hal:
          backend: sim
          sim: {{clock: virtual}}
        daemon:
          run_tail_s: 0.05
          max_clients: 16
          client_idle_s: 30.0
          client_request_s: 2.0
          start_timeout_s: {START_TIMEOUT_S}
    """))
    sock = tmp / "d.sock"
    prefix = f"pamrt_it_{os.getpid()}_{tmp.name[-8:]}"
    log = open(tmp / "daemon.log", "w+")  # noqa: SIM115
    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, str(cfg), str(sock),
                             str(tmp / "state"), prefix, str(FAKE)], stderr=log, text=True)
    t0 = time.monotonic()
    while not daemon_serving(sock):
        assert proc.poll() is None, (tmp / "daemon.log").read_text()
        assert time.monotonic() - t0 < READY_TIMEOUT_S, "daemon did not come up"
        time.sleep(DAEMON_POLL_S)
    proc.sock, proc.state_dir, proc.tmp = sock, tmp / "state", tmp
    proc.log = lambda: (tmp / "daemon.log").read_text()
    yield proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
    log.close()


def _raw(path, data: bytes, timeout=10.0) -> list[dict]:
    """Send ``data``, half-close, every reply line."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(str(path))
    try:
        s.sendall(data)
        s.shutdown(socket.SHUT_WR)
    except (BrokenPipeError, ConnectionResetError):
        pass
    buf = b""
    try:
        while chunk := s.recv(65536):
            buf += chunk
    except ConnectionResetError:
        pass
    s.close()
    return [json.loads(x) for x in buf.splitlines() if x.strip()]


def _ticking(sock) -> int:
    with Client(sock, timeout_s=10) as c:
        t1 = c.request("status")["tick"]
        t0 = time.monotonic()
        while (t2 := c.request("status")["tick"]) == t1:
            assert time.monotonic() - t0 < 5, "the loop stopped ticking"
            time.sleep(0.01)
    return t2


def test_path_is_refused_and_never_opened(daemon, tmp_path):
    fifo = tmp_path / "trap.fifo"
    os.mkfifo(fifo)
    os.chmod(fifo, 0o666)  # the daemon could open it: opening would block on the FIFO
    for path in (str(fifo), "/etc/shadow", "/dev/zero"):
        t0 = time.monotonic()
        with Client(daemon.sock, timeout_s=5) as c, pytest.raises(DaemonError) as e:
            c.request("start", path=path)
        assert e.value.code == "PATH_REFUSED"
        assert time.monotonic() - t0 < 2.0
        assert "root:" not in e.value.message
    # nobody opened the FIFO for reading: a non-blocking writer finds no reader
    with pytest.raises(OSError) as e:
        os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
    assert e.value.errno == 6  # ENXIO
    _ticking(daemon.sock)


_MALFORMED = [
    (b"[" * 10000, "TOO_DEEP"),
    (b'{"a":' * 5000 + b"1" + b"}" * 5000, "TOO_DEEP"),
    (b'{"cmd":"hold","args":{"angle_rad":' + b"9" * 400 + b"}}", "OUT_OF_RANGE"),
    (b'{"cmd":"hold","args":{"angle_rad":NaN}}', "OUT_OF_RANGE"),
    (b'{"cmd":"hold","args":{"angle_rad":1e999}}', "OUT_OF_RANGE"),
    (b'{"cmd":"sim-fault","args":{"name":"supply_loss","params":{"bar":Infinity}}}',
     "OUT_OF_RANGE"),
    (json.dumps({"cmd": "start", "args": {"trajectory": TRAJ.replace(
        "transition_s: 0.5", "transition_s: 1.0e-300")}}).encode(), "INVALID_TRAJECTORY"),
    (json.dumps({"cmd": "start", "args": {"trajectory": TRAJ.replace(
        "start: 0.2", "start: " + "9" * 400)}}).encode(), "INVALID_TRAJECTORY"),
    (json.dumps({"cmd": "start", "args": {"trajectory": "[" * 5000}}).encode(),
     "INVALID_TRAJECTORY"),
    (json.dumps({"cmd": "export", "args": {"run": "../../etc"}}).encode(), "NOT_FOUND"),
    (json.dumps({"cmd": "export", "args": {"run": "x\n"}}).encode(), "NOT_FOUND"),
    (b"\xff\xfe\x00", "BAD_REQUEST"),
    (b'{"cmd":"start","args":{"path":"/etc/shadow"}}', "PATH_REFUSED"),
]


@pytest.mark.parametrize("line, code", _MALFORMED)
def test_every_malformed_request_gets_one_named_error(daemon, line, code):
    replies = _raw(daemon.sock, line + b"\n")
    assert len(replies) == 1, replies
    assert replies[0]["ok"] is False
    assert replies[0]["error"]["code"] == code, replies[0]


def test_no_internal_error_or_traceback_was_logged(daemon):
    for line, _ in _MALFORMED:
        _raw(daemon.sock, line + b"\n")
    log = daemon.log()
    assert "Traceback" not in log and "internal error" not in log and "Recursion" not in log
    assert daemon.poll() is None


def test_abort_answers_within_1s_with_100_idle_connections(daemon):
    idle = []
    for _ in range(100):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(daemon.sock))
        idle.append(s)
    try:
        time.sleep(0.2)  # let the manager accept them all
        for verb in ("abort", "status", "stop"):
            t0 = time.monotonic()
            with Client(daemon.sock, timeout_s=5) as c:
                c.request(verb)
            assert time.monotonic() - t0 < 1.0, verb
    finally:
        for s in idle:
            s.close()
    assert "connected" not in "\n".join(
        x for x in daemon.log().splitlines() if "[debug]" not in x)


def test_slowloris_is_cut_off(daemon):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(daemon.sock))
    s.settimeout(0.25)
    t0 = time.monotonic()
    reply = b""
    for b in b'{"cmd":"status"' + b" " * 200:
        try:
            s.send(bytes([b]))
            reply = s.recv(4096)
        except TimeoutError:
            continue
        except OSError:
            break
        if reply:
            break
    assert json.loads(reply)["error"]["code"] == "SLOW_REQUEST"
    assert time.monotonic() - t0 < 4.0  # client_request_s 2 s
    s.close()


_value = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                               max_size=3),
    max_leaves=12,
)
_VERBS = ["status", "start", "stop", "abort", "hold", "reset", "reset-timing", "runs",
          "export", "sim-fault", "nope", ""]
_KEYS = ["trajectory", "path", "source", "angle_rad", "run", "format", "name", "params"]


@st.composite
def _request(draw) -> bytes:
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return draw(st.binary(max_size=200)).replace(b"\n", b" ")
    if kind == 1:
        return json.dumps(draw(_value)).encode()
    if kind == 2:
        return draw(st.sampled_from([b"[", b'{"a":', b"{", b"1e"])) * draw(st.integers(1, 4000))
    args = draw(st.dictionaries(st.sampled_from(_KEYS), _value | st.sampled_from(
        [TRAJ, TRAJ.replace("0.5", "1e-300"), 1e308, -1e308, 2**70, "../x", "clear"]),
        max_size=3))
    req = {"id": draw(st.integers(-5, 5) | st.text(max_size=4)),
           "cmd": draw(st.sampled_from(_VERBS)), "args": args}
    return json.dumps(req).encode().replace(b"1e+308", draw(st.sampled_from(
        [b"1e+308", b"1e999", b"NaN", b"Infinity", b"9" * 400])))


@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
@given(lines=st.lists(_request(), min_size=1, max_size=3))
def test_fuzz_every_reply_is_one_json_object_with_a_known_code(daemon, lines):
    with Client(daemon.sock, timeout_s=10) as c:
        for line in lines:
            if not line.strip():
                continue  # a blank line is no request (the server skips it, no answer)
            resp = c.roundtrip(line + b"\n")
            assert set(resp) >= {"id", "ok"}
            if not resp["ok"]:
                code = resp["error"]["code"]
                assert code in ERROR_CODES and code != "INTERNAL", resp
            if resp.get("result", {}).get("run_id"):  # a fuzzed start that was valid
                c.request("abort")


def test_after_fuzzing_the_daemon_is_up_and_the_loop_ticks(daemon):
    assert daemon.poll() is None
    _ticking(daemon.sock)
    log = daemon.log()
    assert "Traceback" not in log and "internal error" not in log


def test_start_refuses_what_the_joint_cannot_follow_naming_the_segment(daemon):
    """The daemon validates with the joint's capability (gravity with a slack muscle):
    a descent from near vertical in 1.2 s is refused, with the shortest feasible time."""
    text = ("name: drop\nkind: steps\nstart: 1.4\ndwell_s: 1\ntransition_s: 2\n"
            "steps:\n  - angle: 0.1\n    transition_s: 1.2\n")
    with Client(daemon.sock, timeout_s=5) as c, pytest.raises(DaemonError) as e:
        c.request("start", trajectory=text)
    assert e.value.code == "INVALID_TRAJECTORY"
    assert "steps[0]: transition 1.4 -> 0.1 rad in 1.2 s" in e.value.message
    assert "transition_s >= " in e.value.message
    _ticking(daemon.sock)
