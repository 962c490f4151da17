"""``pam-rt demo [--twin virtual|realtime] [--json] [--out DIR]``: the whole product in
one command.

Starts ``pam-rt daemon`` on the twin (config/sim.yaml) in a temporary runtime directory
(socket + state directory), waits for its sd_notify READY=1 (the demo plays systemd),
runs config/trajectories/paper.yaml with the live dashboard (a progress line when stdout
is not a terminal), prints the paper's metrics and the loop's timing for the recorded run
(overruns, missed slots, stalls and the largest gap), writes the plot PNG and shuts the
daemon down cleanly.

``--twin virtual`` (default): the twin runs inside the control process on the loop's own
clock (``hal.sim.clock: virtual``) paced at ``loop.virtual_speed: 1.0``: the plant advances
exactly one period per tick, so a host stall pauses plant and loop together and costs
only wall time. ``--twin realtime``: the twin in its own free-running process, as a rig
runs; host stalls then show what a rig would suffer (skipped slots, stale inputs).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from pam_rt.commands._common import (
    DEFAULT_SIM_CONFIG,
    CommandError,
    add_json_flag,
    console,
    emit,
)
from pam_rt.commands.control_cmds import wait_for_run
from pam_rt.commands.runs import plot_recorded_run
from pam_rt.commands.status import render_status
from pam_rt.config import dump
from pam_rt.ipc import Client, DaemonError
from pam_rt.manager.runs import RunTiming
from pam_rt.packaged import named
from pam_rt.runtime import recorder
from pam_rt.settings import load_settings

DEFAULT_TRAJECTORY = "paper"  # the shipped config/trajectories/paper.yaml
#: The twin variants (``--twin``): hal.sim.clock of the daemon the demo starts.
TWINS = ("virtual", "realtime")
#: ``--twin virtual`` paces the loop at this multiple of real time (a demo to watch).
DEMO_VIRTUAL_SPEED = 1.0
#: How long the daemon may take to report READY=1, s.
READY_TIMEOUT_S = 60.0
#: The notify reader's receive timeout (how soon it notices close()), s.
NOTIFY_READ_TIMEOUT_S = 0.2
#: close() waits this long for the notify reader to take the last messages, s.
NOTIFY_CLOSE_TIMEOUT_S = 5.0
#: Dashboard / progress refresh, s.
REFRESH_S = 0.25
#: Progress line interval when stdout is not a terminal, s.
PLAIN_PROGRESS_S = 5.0
#: The paper's figures for its experiment (Section 4), for comparison.
PAPER = {
    "steady_state_rel_error": "< 2 % (except state 4)",
    "max_abs_error_climb": "0.46 rad (0.1 -> 1.27 rad)",
    "max_abs_error_descent": "0.25 rad (0.75 -> 0.23 rad)",
    "max_velocity_error_accel": "1.458 rad/s",
    "max_velocity_error_decel": "1.261 rad/s",
    "max_overshoot": "none",
}


class _NotifyListener:
    """A datagram socket standing in for systemd's $NOTIFY_SOCKET, read all the time as
    systemd reads it: the kernel queues only ``net.unix.max_dgram_qlen`` datagrams (10 by
    default), and the daemon drops what does not fit, STOPPING=1 at the end among them."""

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(NOTIFY_READ_TIMEOUT_S)
        self.messages: list[str] = []
        self._seen = 0
        self._closing = threading.Event()
        self._reader = threading.Thread(target=self._read, name="notify", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        # once close() asks, read on until the queue is empty (a recv that times out)
        while True:
            try:
                self.messages.append(self.sock.recv(4096).decode("utf-8", "replace"))
            except TimeoutError:
                if self._closing.is_set():
                    return
            except OSError:
                return

    def poll(self) -> list[str]:
        """The messages received since the last poll."""
        n = len(self.messages)
        new, self._seen = self.messages[self._seen:n], n
        return new

    def ready(self) -> bool:
        return any("READY=1" in m.split("\n") for m in self.messages)

    def close(self) -> None:
        self._closing.set()
        self._reader.join(NOTIFY_CLOSE_TIMEOUT_S)
        self.sock.close()


def _demo_config(config: Path, twin: str, run_dir: Path,
                 virtual_speed: float = DEMO_VIRTUAL_SPEED) -> Path:
    """``config`` with ``hal.sim.clock: twin`` (and, virtual, ``loop.virtual_speed``),
    written into ``run_dir`` with its paths made absolute; ``config`` itself if it says
    so already."""
    settings = load_settings(config)
    sim = settings.hal.sim
    if settings.hal.backend != "sim" or sim is None:
        raise CommandError(f"{config}: the demo runs on the twin (hal.backend: sim)")
    loop = settings.loop
    speed = virtual_speed if twin == "virtual" else loop.virtual_speed
    if sim.clock == twin and loop.virtual_speed == speed:
        return config
    settings = dataclasses.replace(
        settings, hal=dataclasses.replace(settings.hal, sim=dataclasses.replace(sim, clock=twin)),
        loop=dataclasses.replace(loop, virtual_speed=speed))
    out = run_dir / f"demo-{twin}.yaml"
    dump(settings, out, header=f"{config} with hal.sim.clock: {twin} (pam-rt demo)")
    return out


def _run_timing(data, rate_hz: float) -> dict[str, Any]:
    """The run's stalls (from its records) and its worst tracking error."""
    rt = RunTiming(rate_hz)
    rt.feed(data)
    tracking = data[data["state"] == 2]
    err = np.abs(tracking["r"] - tracking["theta"])
    return {"missed_slots": rt.missed_slots, "stalls": rt.stalls,
            "largest_gap_s": rt.largest_gap_s,
            "max_tracking_error_rad": float(err.max()) if err.size else None}


def _start_daemon(config: Path, run_dir: Path, notify: _NotifyListener, log) -> subprocess.Popen:
    env = dict(os.environ, NOTIFY_SOCKET=str(notify.path))
    env.pop("WATCHDOG_USEC", None)
    env.pop("JOURNAL_STREAM", None)
    cmd = [sys.executable, "-m", "pam_rt.cli", "daemon", "--config", str(config),
           "--socket", str(run_dir / "pam-rt.sock"), "--state-dir", str(run_dir / "state")]
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=log, start_new_session=True)


def _wait_ready(proc: subprocess.Popen, notify: _NotifyListener, log_path: Path) -> None:
    t0 = time.monotonic()
    while not notify.ready():
        if proc.poll() is not None:
            raise CommandError(f"the daemon exited with code {proc.returncode} before READY:\n"
                               + _tail(log_path))
        if time.monotonic() - t0 > READY_TIMEOUT_S:
            raise CommandError(f"the daemon did not report READY within {READY_TIMEOUT_S:g} s:\n"
                               + _tail(log_path))
        time.sleep(0.05)


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def _metrics(header: dict[str, Any], data) -> dict[str, Any]:
    """The paper's tracking metrics for a recorded run (pam_rt.analysis.metrics)."""
    from pam_rt.analysis.metrics import tracking_metrics
    from pam_rt.control.reference import Trajectory
    from pam_rt.files.trajectory import Segment

    segs = [Segment.from_json(s) for s in header["trajectory"]["segments"]]
    traj = Trajectory(segs, name=header["trajectory"]["name"])
    tracking = data[data["state"] == 2]
    t = tracking["t"] - tracking["t"][0]
    return tracking_metrics(traj, t, tracking["r"], tracking["rd"], tracking["theta"],
                            tracking["omega"])


def _render_metrics(m: dict[str, Any]) -> Table:
    t = Table(title="tracking metrics (paper Section 4)", title_justify="left")
    t.add_column("metric")
    t.add_column("this run", justify="right")
    t.add_column("paper", justify="right")
    for k in PAPER:
        v = m.get(k)
        if isinstance(v, list):  # one per steady state: the worst one
            vals = [x for x in v if x == x]
            cell = f"max {100 * max(vals):.2f} % ({len(vals)} states)" if vals else "-"
        elif isinstance(v, int | float) and v == v:
            cell = f"{v:.4g}"
        else:
            cell = "-"
        t.add_row(k, cell, PAPER[k])
    return t


def _demo(args: argparse.Namespace) -> int:
    traj_path = named(args.trajectory, "trajectory")
    text = traj_path.read_text(encoding="utf-8")
    run_dir = Path(tempfile.mkdtemp(prefix="pam-rt-demo-"))
    out_dir = Path(args.out) if args.out else Path.cwd()
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / "daemon.log"
    notify = _NotifyListener(run_dir / "notify.sock")
    tty = console.is_terminal and not args.json
    proc = None
    result: dict[str, Any] = {}
    try:
        config = _demo_config(Path(args.config), args.twin, run_dir, args.virtual_speed)
        with open(log_path, "wb") as log:
            if not args.json:
                how = ("on the loop's clock, in the control process" if args.twin == "virtual"
                       else "in real time, in its own process")
                console.print(f"starting the daemon on the twin {how} (runtime dir "
                              f"{run_dir}) ...")
            proc = _start_daemon(config, run_dir, notify, log)
            _wait_ready(proc, notify, log_path)
            with Client(run_dir / "pam-rt.sock", timeout_s=30.0) as c:
                _clear_startup_fault(c, quiet=args.json)
                try:
                    started = c.request("start", trajectory=text, source=str(traj_path.resolve()))
                except DaemonError as exc:
                    raise CommandError(f"{exc.code}: {exc.message}") from None
                if not args.json:
                    console.print(f"running [bold]{started['name']}[/] "
                                  f"({started['duration_s']:.1f} s) as run {started['run_id']}")
                t_run = time.monotonic()
                if tty:
                    from rich.live import Live

                    with Live(console=console, refresh_per_second=8, transient=True) as live:
                        final = wait_for_run(c, started, progress=False,
                                             on_status=lambda st: live.update(render_status(st)))
                else:
                    final = _wait_plain(c, started, quiet=args.json)
                run_wall_s = time.monotonic() - t_run  # the run's wall time, s
                status = c.request("status")
                state_dir = Path(status["state_dir"])
            header, data = recorder.load_run(state_dir, started["run_id"])
            if len(data) == 0:
                raise CommandError("the run recorded no ticks")
            metrics = _metrics(header, data)
            try:
                png: Path | None = plot_recorded_run(state_dir, started["run_id"],
                                                     out_dir / "demo.png")
                plot_error = None
            except CommandError as exc:  # e.g. matplotlib missing: the rest still counts
                png, plot_error = None, str(exc)
            csv = recorder.export_run(state_dir, started["run_id"], "csv", out_dir / "demo.csv")
            result = {
                "run_id": started["run_id"], "twin": args.twin, "end": final,
                "metrics": metrics,
                "plot": str(png) if png else None, "plot_error": plot_error,
                "csv": str(csv), "n_ticks": int(len(data)),
                # from the started run to its end, s (paced: the trajectory's duration)
                "run_wall_s": run_wall_s, "duration_s": started["duration_s"],
                "timing_us": status["timing_us"], "overruns": status["overruns"],
                # the run's own: slots skipped, how many stalls, the longest, s
                **_run_timing(data, header["rate_hz"]),
                "ring_overflows": status["ring_overflows"], "rt_degraded": status["rt_degraded"],
                "rt_reasons": status["rt_reasons"],
            }
            with Client(run_dir / "pam-rt.sock") as c:
                c.request("shutdown")
            rc = proc.wait(30)
            result["daemon_exit_code"] = rc
            notify.close()  # after the daemon's last message: the reader takes it
            result["notify"] = [m for m in notify.messages if "READY" in m or "STOPPING" in m]
    finally:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        notify.close()
        shutil.rmtree(run_dir, ignore_errors=True)

    def render() -> None:
        end = result["end"]
        fault = f" ({end['fault']})" if end.get("fault") else ""
        console.print(f"run {result['run_id']}: {result['n_ticks']} ticks, ended in "
                      f"{end.get('end_state')}{fault}, {result['run_wall_s']:.1f} s wall for "
                      f"a {result['duration_s']:.1f} s trajectory", highlight=False)
        console.print(_render_metrics(result["metrics"]))
        tm = result["timing_us"]
        console.print(f"loop ({result['twin']} twin): exec p99 {tm['exec']['p99']:.1f} us, "
                      f"lateness p99 {tm['lateness']['p99']:.1f} us, overruns "
                      f"{result['overruns']}, missed slots {result['missed_slots']} in "
                      f"{result['stalls']} stalls (largest gap "
                      f"{1e3 * result['largest_gap_s']:.1f} ms), ring overflows "
                      f"{result['ring_overflows']}"
                      + (f"  [yellow]RT degraded: {result['rt_reasons']}[/]"
                         if result["rt_degraded"] else ""))
        console.print(f"plot: {result['plot'] or result['plot_error']}\ndata: {result['csv']}")
        console.print(f"daemon stopped (exit {result['daemon_exit_code']})")

    emit(args, result, render)
    if result.get("daemon_exit_code") != 0:
        return 1
    return 3 if result["end"].get("end_state") == "FAULT" else 0


def _clear_startup_fault(c: Client, quiet: bool) -> None:
    """A FAULT latched before anything ran (e.g. a sensor glitch while the twin started):
    say so, reset once, and wait until the loop measures an angle."""
    st = c.request("status")
    if st["state"] != "FAULT":
        return
    if not quiet:
        console.print(f"[yellow]the loop latched {st['fault']} at start-up "
                      f"({st.get('fault_reason')}); resetting[/]")
    try:
        c.request("reset")
    except DaemonError as exc:
        raise CommandError(f"{exc.code}: {exc.message}") from None
    t0 = time.monotonic()
    while c.request("status").get("theta_meas_rad") is None:
        if time.monotonic() - t0 > READY_TIMEOUT_S:
            raise CommandError("the loop measures no angle after reset")
        time.sleep(0.05)


def _wait_plain(c: Client, started: dict[str, Any], quiet: bool) -> dict[str, Any]:
    last_print = [0.0]

    def on_status(st: dict[str, Any]) -> None:
        now = time.monotonic()
        if quiet or now - last_print[0] < PLAIN_PROGRESS_S:
            return
        last_print[0] = now
        el = st.get("traj_elapsed_s") or 0.0
        print(f"  {st['state']:9s} {el:6.1f}/{started['duration_s']:.1f} s  theta "
              f"{(st.get('theta_meas_rad') or 0):.3f} rad  "
              f"r {(st.get('reference_rad') or 0):.3f} rad  "
              f"p {(st.get('p_meas_bar') or 0):.2f} bar  overruns {st.get('overruns')}",
              flush=True)

    return wait_for_run(c, started, progress=False, on_status=on_status)


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the paper's trajectory on the twin through the daemon "
                       "(dashboard, metrics, plot)")
    p.add_argument("--out", metavar="DIR", help="where demo.png and demo.csv go (default: .)")
    p.add_argument("--config", default=str(DEFAULT_SIM_CONFIG), help=argparse.SUPPRESS)
    p.add_argument("--twin", choices=TWINS, default="virtual",
                   help="virtual (default): the twin on the loop's clock, in the control "
                   "process, at real-time pace; realtime: the twin in its own free-running "
                   "process, as a rig runs")
    # tests: the virtual twin faster than real time (the product demo is to be watched)
    p.add_argument("--virtual-speed", type=float, default=DEMO_VIRTUAL_SPEED,
                   help=argparse.SUPPRESS)
    p.add_argument("--trajectory", default=DEFAULT_TRAJECTORY, metavar="YAML|NAME",
                   help="trajectory to run, a file or a shipped name (default: paper)")
    add_json_flag(p)
    p.set_defaults(func=_demo)
