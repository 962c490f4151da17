"""Helpers for tests that wait on other processes: wait for a condition, never a fixed time.

Importable as ``tests.helpers`` (the root conftest puts the repository root on the path).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")

#: Default deadline of :func:`wait_until`, s: generous, so that a loaded machine (a CPU hog
#: on every core) only makes a wait longer, never a test fail; a condition that never
#: comes still fails the test, after this long.
DEADLINE_S = 30.0
#: Poll interval of :func:`wait_until`, s.
POLL_S = 0.01
#: ``daemon.start_timeout_s`` of the tests' daemons, s (config/sim.yaml: 20 s). A control
#: process's start-up (imports, plant, controller) is about 1.5 s of CPU; with a CPU hog on
#: every core and the suite's parallel workers it can get under a tenth of a CPU, and once
#: took over 20 s. A control loop that never ticks still fails, after this long.
START_TIMEOUT_S = 60.0
#: How long a test waits for a daemon to be ready (READY=1, or serving after its first
#: tick), s: longer than its control process may take to start.
READY_TIMEOUT_S = START_TIMEOUT_S + 30.0


def wait_until(pred: Callable[[], T], what: str, timeout_s: float = DEADLINE_S,
               poll_s: float = POLL_S) -> T:
    """Call ``pred`` until it returns something truthy and return that; raise
    AssertionError naming ``what`` if ``timeout_s`` passes first."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


def unlink_shm(prefix: str) -> None:
    """Unlink every shared-memory segment whose name starts with ``prefix``."""
    import os

    for name in os.listdir("/dev/shm"):
        if name.startswith(prefix):
            try:
                os.unlink(f"/dev/shm/{name}")
            except OSError:
                pass


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``pam_rt.cli.main(argv)`` in this process: (exit code, stdout, stderr). An argparse
    error (SystemExit) gives its code, as the program's exit would."""
    import contextlib
    import io

    from pam_rt import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, out.getvalue(), err.getvalue()


def daqmx_driver_installed() -> bool:
    """Whether the NI-DAQmx C library is installed (tests of the no-driver path skip)."""
    try:
        import nidaqmx.system

        nidaqmx.system.System.local()
        return True
    except Exception:  # noqa: BLE001 - DaqNotFoundError or a broken install
        return False


def required_config_yaml() -> str:
    """The keys every daemon configuration file must state (config/sim.yaml's calibration
    and safety limits, the 1 kHz controller) as YAML lines to put in front of a test's own
    minimal configuration."""
    import json

    from pam_rt.config import load_raw
    from tests.paths import REPO_ROOT

    safety = load_raw(REPO_ROOT / "config" / "sim.yaml")["safety"]
    control = {"controller": str(REPO_ROOT / "config/controllers/paper_M8_1000hz.yaml")}
    return (f"calibration_dir: {REPO_ROOT / 'calibration'}\nsafety: {json.dumps(safety)}\n"
            f"control: {json.dumps(control)}\n")


def script(actions):
    """An ``on_tick`` callback for the control loop running ``actions[tick](loop)``."""

    def on_tick(loop):
        fn = actions.get(loop.ex.tick)
        if fn is not None:
            fn(loop)

    return on_tick


#: Poll interval while a daemon starts, s: each poll is a connection and a status request
#: the starting manager serves, so poll gently (a loaded host starts it slowly enough).
DAEMON_POLL_S = 0.05


def daemon_serving(sock) -> bool:
    """The daemon at ``sock`` has started: its socket answers and its loop has ticked
    (the socket serves ``status`` from before that, while the daemon starts)."""
    from pam_rt.ipc import Client, DaemonError

    if not Path(sock).exists():
        return False
    try:
        with Client(sock, timeout_s=5.0) as c:
            return not c.request("status").get("starting", False)
    except DaemonError:
        return False


#: Daemon overrides for tests that need no wall time: the twin inside the control process
#: on the loop's clock (a host stall pauses plant and loop together), paced at
#: ``VIRTUAL_SPEED`` x real time (``loop.virtual_speed``).
VIRTUAL_SPEED = 4.0
VIRTUAL = {"hal.sim.clock": "virtual", "loop.virtual_speed": VIRTUAL_SPEED}


def steps_yaml(name: str, start: float, angles: list[float], dwell_s: float,
               transition_s: float) -> str:
    """A ``kind: steps`` trajectory file's text: from ``start`` (rad) through ``angles``
    (rad), each transition ``transition_s`` long and each dwell ``dwell_s`` long (s)."""
    steps = "".join(f"  - angle: {a}\n" for a in angles)
    return (f"name: {name}\nkind: steps\nstart: {start}\ndwell_s: {dwell_s}\n"
            f"transition_s: {transition_s}\nsteps:\n{steps}")


def write_runs(state_dir: Path, run_ids: list[str]) -> Path:
    """Record a tiny complete run (4 ticks) under each id in ``state_dir``; the dir."""
    import numpy as np

    from pam_rt.runtime import recorder as rec

    dt = np.dtype([("tick", "<u8"), ("t", "<f8")])
    for rid in run_ids:
        r = rec.RunRecorder(state_dir, rid, dt, {"rate_hz": 1000.0})
        r.append(np.zeros(4, dt))
        r.close()
    return state_dir
