"""Fixtures shared by every tier: paths, the twin's plant and model set (loaded once per
session), settings, unique shared-memory prefixes, the twin process, and the daemon as a
subprocess on the simulated HAL driven only through the CLI.

Waiting on another process is always for a condition (``tests.helpers.wait_until``),
with a generous deadline, never for a fixed time.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from hypothesis import settings as hypothesis_settings

from pam_rt.config import dump, load_raw
from pam_rt.files.model_set import load_model_set
from pam_rt.ipc import Client
from pam_rt.model.params import load_plant
from pam_rt.settings import load_settings
from tests.helpers import (
    DEADLINE_S,
    READY_TIMEOUT_S,
    START_TIMEOUT_S,
    run_cli,
    unlink_shm,
    wait_until,
)
from tests.paths import REPO_ROOT, with_checkout_paths

#: In CI (``CI`` set, as .ci/run sets it) hypothesis draws the same examples every run: a
#: fresh machine has no example database, and whether a change lands must not depend on a
#: random draw. Elsewhere it explores anew each run.
hypothesis_settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    hypothesis_settings.load_profile("ci")

#: ``--cost=N`` (tests/cost.py): the tests that cost the most CPU.
pytest_plugins = ["tests.cost"]

#: A process asked to exit (SIGTERM) must have exited within this long, s.
EXIT_TIMEOUT_S = 30.0


#: Tests that must not overlap one another under pytest-xdist (``--dist loadgroup`` runs a
#: group's tests one after the other on one worker). "rt": a real-time control loop
#: (SCHED_FIFO, pinned to ``rt.cpu``) or the real-time twin process (SCHED_FIFO, kept off
#: that CPU), whose test asserts wall-clock timing: the loop's period, a refusal within
#: 1 s, a twin that keeps real time or goes stale, bench/latency figures. Two of them at
#: once would share the pinned CPU and the twin's, and measure each other. Keys are
#: module paths, or ``path::test`` for one test of a module.
XDIST_GROUPS = {
    "rt": (
        "tests/hil/test_lifecycle_hil.py",
        "tests/hil/test_protocol_hil.py",
        "tests/hil/test_sim_fault_hil.py",
        "tests/hil/test_daemon_hil.py::test_sigkill_of_control_process_manager_takes_over",
        "tests/integration/test_controlproc_process.py",
        "tests/integration/test_runtime_simproc.py",
        "tests/integration/test_runtime_commands.py",
    ),
}


def _xdist_group(item) -> str | None:
    """The item's xdist group: its XDIST_GROUPS entry, else its module's path when it uses
    a module- or class-scoped fixture of its module (the workers would each set it up:
    an identification, a design, a daemon), else None (any worker)."""
    path, _, rest = item.nodeid.partition("::")
    name = rest.split("[")[0]
    for group, keys in XDIST_GROUPS.items():
        if path in keys or f"{path}::{name}" in keys:
            return group
    for defs in item._fixtureinfo.name2fixturedefs.values():
        if any(d.scope in ("module", "class") and d.baseid.startswith(path) for d in defs):
            return path
    return None


def pytest_collection_modifyitems(items):
    for item in items:
        if "tests/hil/" in Path(str(item.fspath)).as_posix():
            item.add_marker(pytest.mark.hil)
        group = _xdist_group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


# --------------------------------------------------------------------------- paths


@pytest.fixture(scope="session")
def calibration_dir() -> Path:
    return REPO_ROOT / "calibration"


@pytest.fixture(scope="session")
def sim_config() -> Path:
    """The daemon configuration on the digital twin."""
    return REPO_ROOT / "config" / "sim.yaml"


@pytest.fixture(scope="session")
def rig_config() -> Path:
    """The daemon configuration on the NI cDAQ rig."""
    return REPO_ROOT / "config" / "rig.yaml"


@pytest.fixture(scope="session")
def trajectories_dir() -> Path:
    return REPO_ROOT / "config" / "trajectories"


# --------------------------------------------------------------------------- models


@pytest.fixture(scope="session")
def plant(calibration_dir):
    """The twin's plant (calibration/*.yaml); frozen, so one for the whole session."""
    return load_plant(calibration_dir)


@pytest.fixture(scope="session")
def model_set(calibration_dir):
    """calibration/model_set.yaml (the paper's Table 3)."""
    return load_model_set(calibration_dir / "model_set.yaml")


@pytest.fixture(scope="session")
def sim_settings(sim_config):
    return load_settings(sim_config)


@pytest.fixture(scope="session")
def rig_settings(rig_config):
    return load_settings(rig_config)


# --------------------------------------------------------------------------- processes


@pytest.fixture
def shm_prefix():
    """A shared-memory prefix no other test uses; what is left under it is unlinked."""
    prefix = f"pamt{os.getpid()}_{uuid.uuid4().hex[:8]}"
    yield prefix
    unlink_shm(prefix)


@pytest.fixture
def start_twin(sim_config):
    """``start_twin(prefix, config=sim.yaml)`` -> (twin process, observer RemoteSimHal).

    The observer does not touch the valve. At the end the observer is closed and a twin
    still running (stopped ones are continued first) must exit 0 on SIGTERM.
    """
    from pam_rt.twin import process as twin_process

    started: list[tuple[subprocess.Popen, object]] = []

    def start(prefix: str, config: Path | None = None, **popen):
        cfg = sim_config if config is None else config
        p = subprocess.Popen(twin_process.command(cfg, prefix), **popen)
        try:
            hal = twin_process.attach_remote(cfg, prefix, timeout_s=DEADLINE_S)
        except BaseException:
            p.kill()
            p.wait()
            raise
        started.append((p, hal))
        return p, hal

    yield start
    for p, hal in started:
        hal.close()
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)
            p.send_signal(signal.SIGTERM)
            assert p.wait(EXIT_TIMEOUT_S) == 0


class Daemon:
    """One daemon subprocess (``pam-rt daemon``) on the simulated HAL and a CLI to talk
    to it. Its own socket, state directory, sd_notify socket and shared-memory prefix,
    so daemons can run concurrently."""

    def __init__(self, tmp: Path, config: Path, overrides: dict | None = None):
        self.tmp = tmp
        cfg = with_checkout_paths(load_raw(config))
        overrides = {"daemon.start_timeout_s": START_TIMEOUT_S, **(overrides or {})}
        for dotted, value in overrides.items():
            node = cfg
            *parents, last = dotted.split(".")
            for k in parents:
                node = node.setdefault(k, {})
            node[last] = value
        self.config = tmp / "daemon.yaml"
        dump(cfg, self.config)
        self.socket = tmp / "pam-rt.sock"
        self.state_dir = tmp / "state"
        self.log_path = tmp / "daemon.log"
        self.notify_path = tmp / "notify.sock"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        self.notify.settimeout(0.2)
        self.messages: list[str] = []
        # systemd reads its notify socket all the time; so must we (the queue is short)
        self._closing = threading.Event()
        self._reader = threading.Thread(target=self._read_notify, daemon=True)
        self._reader.start()
        self.prefix = f"pamrt_hil_{os.getpid()}_{uuid.uuid4().hex[:8]}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Daemon:
        env = dict(os.environ, NOTIFY_SOCKET=str(self.notify_path), WATCHDOG_USEC="2000000",
                   PYTHONUNBUFFERED="1")
        env.pop("JOURNAL_STREAM", None)
        self._log = open(self.log_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pam_rt.cli", "daemon", "--config", str(self.config),
             "--socket", str(self.socket), "--state-dir", str(self.state_dir),
             "--shm-prefix", self.prefix],
            stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True)

        def ready() -> bool:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited {self.proc.returncode}:\n{self.log()}")
            return "READY=1" in self.poll_notify()

        wait_until(ready, "the daemon's READY=1", READY_TIMEOUT_S)
        return self

    def _read_notify(self) -> None:
        # after close() asks, read on until the queue is empty (a recv that times out)
        while True:
            try:
                self.messages.append(self.notify.recv(4096).decode())
            except TimeoutError:
                if self._closing.is_set():
                    return
            except OSError:
                return

    def poll_notify(self) -> str:
        return "\n".join(self.messages)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def cli(self, *args: str, check: bool = True, timeout: float = 120,
            process: bool = False) -> tuple[int, dict]:
        """``pam-rt ARGS --socket S --json``; (exit code, parsed JSON or {}).

        By default ``pam_rt.cli.main`` in this process (stdout and stderr captured): the
        same parser, command and client code, without a Python start-up per call (half a
        second of CPU, seconds on a loaded machine). ``process=True`` runs it as its own
        process (``python -m pam_rt.cli``, ``timeout`` s), as a user does, and from
        another thread than the main one (the in-process call's Ctrl-C handling needs it).
        """
        argv = [*args, "--socket", str(self.socket), "--json"]
        if process:
            p = subprocess.run([sys.executable, "-m", "pam_rt.cli", *argv],
                               capture_output=True, text=True, timeout=timeout)
            rc, stdout, stderr = p.returncode, p.stdout, p.stderr
        else:
            rc, stdout, stderr = run_cli(argv)
        try:
            out = json.loads(stdout) if stdout.strip() else {}
        except ValueError:
            out = {"stdout": stdout}
        if check and rc != 0:
            raise AssertionError(f"pam-rt {' '.join(args)} -> {rc}: {stdout}"
                                 f"{stderr}\n--- daemon log:\n{self.log()}")
        out.setdefault("_stderr", stderr)
        return rc, out

    def status(self, process: bool = False) -> dict:
        """``pam-rt status --json``."""
        return self.cli("status", process=process)[1]

    def request(self, cmd: str, **args) -> dict:
        """One request on the socket from this process. For polling: a CLI process per
        poll costs seconds on a loaded machine (the answer is the same)."""
        with Client(self.socket) as c:
            return c.request(cmd, **args)

    def wait_state(self, *states: str, timeout: float = DEADLINE_S) -> dict:
        t0 = time.monotonic()
        while True:
            st = self.request("status")
            if st["state"] in states:
                return st
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"state {st['state']} not in {states} after {timeout} s")
            time.sleep(0.1)

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        else:  # killed by a test: reap whatever is left of its process group
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self._log.close()
        self._closing.set()  # the reader takes the last messages, then ends
        self._reader.join(EXIT_TIMEOUT_S)
        self.notify.close()
        unlink_shm(self.prefix)
        return self.proc.returncode


@pytest.fixture
def make_daemon(tmp_path, sim_config):
    """``make_daemon(overrides={"dotted.key": value}, name="d")``: a started Daemon on
    config/sim.yaml with the overrides; stopped (SIGTERM) at the end."""
    made: list[Daemon] = []

    def make(overrides: dict | None = None, name: str = "d") -> Daemon:
        (tmp_path / name).mkdir()
        d = Daemon(tmp_path / name, sim_config, overrides)
        made.append(d)
        return d.start()

    yield make
    for d in made:
        d.stop()


@pytest.fixture
def traj(tmp_path):
    """``traj(text, name="t.yaml")``: the text written as a trajectory file; its path."""

    def write(text: str, name: str = "t.yaml") -> str:
        p = tmp_path / name
        p.write_text(text)
        return str(p)

    return write
