"""The twin as its own process: the simulated rig that outlives the control process.

``python -m pam_rt.twin.process --config FILE --shm-prefix P`` creates the segment
``<P>_twin`` (layout: :mod:`pam_rt.hal.sim_remote`), then runs the :class:`Twin` (behind
a :class:`SimHal` with the real-time clock) in a fixed-rate inner loop of
``--substep-us`` (default 250 us): each iteration applies the latest commanded valve
voltage, advances the plant by the measured elapsed time (sub-stepped by the twin),
samples the transducers and publishes the volts and the plant state under a seqlock.

Like the NI 9269, which holds its last output when the program driving it dies, the
twin keeps applying the last commanded voltage whatever happens to its clients. Fault
injection requests (the names of ``SimHal.inject``) arrive through the segment and are
acknowledged; ``read_error``/``write_error`` are raised by the clients' RemoteSimHal.

SIGTERM/SIGINT (or a client's shutdown request): leave the loop once the safe voltage is
applied (at most :data:`STOP_LINGER_S` later), mark the segment stopped, unlink it, exit 0.
The wait matters when the manager dies: its parent-death signal reaches the twin and the
control process at once, and the control process writes the safe voltage on its way out,
which a rig's output module would apply too. (The twin cannot tell an orphaning from a
stop by ``getppid()``: the kernel sends the signal when the forking *thread* exits, while
the manager's other threads still stand in as the parent.) The process asks
for SCHED_FIFO ``hal.sim.priority`` (below the loop's) and locks its memory when allowed
(it plays hardware, which no scheduler pauses), degraded otherwise, and publishes
what it got (``RT_PRIORITY``) and its step (``SUBSTEP_NS``) in the segment.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from pam_rt.hal.sim import FAULT_NAMES, SimHal
from pam_rt.hal.sim_faults import check_fault
from pam_rt.hal.sim_remote import TWIN_STALE_S, RemoteSimHal, TwinLayout, twin_segment_name
from pam_rt.model.params import load_plant
from pam_rt.runtime.rt import RtReport, apply_rt, keep_off_cpu
from pam_rt.runtime.shm import Segment
from pam_rt.settings import RtSettings, Settings, load_settings
from pam_rt.settings.sim import SimSettings

__all__ = ["command", "attach_remote", "run", "main", "DEFAULT_SUBSTEP_US"]

#: Inner loop period of the twin process, us.
DEFAULT_SUBSTEP_US = 250.0
#: After SIGTERM/SIGINT the twin goes on applying commands until it has applied the safe
#: voltage, or this long, s.
STOP_LINGER_S = 3.0


def command(config_path: str | Path, prefix: str, substep_us: float | None = None) -> list[str]:
    """argv that starts the twin process for a daemon config and shm prefix."""
    argv = [sys.executable, "-m", "pam_rt.twin.process", "--config", str(config_path),
            "--shm-prefix", prefix]
    if substep_us is not None:
        argv += ["--substep-us", str(substep_us)]
    return argv


def attach_remote(
    config_path: str | Path | None,
    prefix: str,
    timeout_s: float = 10.0,
    *,
    settings: Settings | None = None,
    safe_on_open: bool = False,
    stale_s: float = TWIN_STALE_S,
    io: bool = False,
    frozen_wait: bool = False,
) -> RemoteSimHal:
    """An opened :class:`RemoteSimHal` on the twin process of ``prefix``.

    By default it does not touch the valve on open (an observer, or the manager's
    fallback connection); ``write_safe()`` drives the safe voltage. ``io``: its reads
    and writes cost the simulated I/O time of ``hal.sim.io`` (as the control process's).
    ``frozen_wait``: its reads wait for a twin frozen by the host
    (``hal.sim.frozen_twin_wait_s``, as the control process's).
    """
    if settings is None:
        settings = load_settings(config_path)
    valve = load_plant(settings.calibration_dir).valve
    hal = RemoteSimHal(
        prefix,
        valve.safe_voltage_V,
        valve.command.min_V,
        valve.command.max_V,
        stale_s=stale_s,
        attach_timeout_s=timeout_s,
        safe_on_open=safe_on_open,
        io=settings.hal.sim.io if io and settings.hal.sim is not None else None,
        frozen_wait_s=(settings.hal.sim.frozen_twin_wait_s
                       if frozen_wait and settings.hal.sim is not None else 0.0),
        frozen_after_s=(settings.hal.sim.frozen_twin_after_s
                        if settings.hal.sim is not None else 0.005),
    )
    hal.open()
    return hal


class _Stop:
    flag = False


def _on_signal(signum, frame) -> None:  # noqa: ARG001
    _Stop.flag = True


def _apply_rt(settings: Settings, sim: SimSettings) -> RtReport:
    """The twin's own real-time set-up: off the loop's CPU, SCHED_FIFO ``hal.sim.priority``
    and the memory locked when ``rt.mlock`` (a page fault would freeze the "hardware");
    what the OS refuses is reported (degraded), never fatal."""
    keep_off_cpu(settings.rt.cpu)  # sharing the loop's CPU would evict its caches
    return apply_rt(RtSettings(priority=sim.priority, cpu=None, mlock=settings.rt.mlock,
                               gc_freeze=False, cpu_dma_latency_us=None), announce=False)


def run(settings: Settings, prefix: str, substep_us: float = DEFAULT_SUBSTEP_US,
        *, announce: bool = True) -> int:
    """Run the twin until SIGTERM/SIGINT or a shutdown request; returns the exit code."""
    plant = load_plant(settings.calibration_dir)
    sim = settings.hal.sim if settings.hal.sim is not None else SimSettings()
    # the twin plays the hardware: the I/O time is its clients' (hal.sim.io), not its own
    sim = dataclasses.replace(sim, clock="realtime", io=dataclasses.replace(sim.io, enabled=False))
    dt = substep_us * 1e-6
    hal = SimHal(plant, sim, period_s=dt)
    L = TwinLayout
    seg = Segment(twin_segment_name(prefix), L.SIZE, create=True)
    f = np.ndarray((L.WORDS,), np.float64, buffer=seg.buf)
    i = f.view(np.int64)
    req = np.ndarray((L.REQ_BYTES,), np.uint8, buffer=seg.buf, offset=L.REQ_OFF)
    ack = np.ndarray((L.ACK_BYTES,), np.uint8, buffer=seg.buf, offset=L.ACK_OFF)
    prev = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    _Stop.flag = False
    out = np.zeros(2)
    try:
        f[:] = 0.0
        i[L.PID] = os.getpid()
        hal.open()
        f[L.U_CMD] = hal.safe_voltage
        rt = _apply_rt(settings, sim)
        i[L.RT_PRIORITY] = rt.priority if rt.fifo else 0
        i[L.SUBSTEP_NS] = int(round(dt * 1e9))
        tw = hal.twin
        last_cmd = float(f[L.U_CMD])
        last_req = 0

        def publish() -> None:
            i[L.SENSOR_SEQ] += 1
            f[L.V_P] = out[0]
            f[L.V_THETA] = out[1]
            f[L.T_PLANT] = tw.t
            f[L.U_APPLIED] = hal.applied_volts
            f[L.THETA] = tw.theta
            f[L.OMEGA] = tw.omega
            f[L.P_BAR] = tw.p_bar
            i[L.SENSOR_SEQ] += 1

        hal.read(out)
        publish()
        i[L.MAGIC] = L.MAGIC_VALUE
        i[L.READY] = 1
        if announce:
            print(f"pam-rt twin[{os.getpid()}]: running ({rt.summary()}), "
                  f"{twin_segment_name(prefix)}, "
                  f"{1e6 / substep_us:.0f} Hz", file=sys.stderr, flush=True)
        now = time.monotonic
        nxt = now() + dt
        linger_until = None
        while i[L.SHUTDOWN] == 0:
            if _Stop.flag:
                # let a dying control process's safe write land first (see the docstring)
                if linger_until is None:
                    linger_until = now() + STOP_LINGER_S
                elif last_cmd == hal.safe_voltage or now() > linger_until:
                    break
            c = float(f[L.U_CMD])
            if c != last_cmd:
                last_cmd = c
                hal.write(c)
            hal.read(out)
            publish()
            i[L.HEARTBEAT] += 1
            rs = i[L.FAULT_REQ_SEQ]
            if rs != last_req and not (i[L.FAULT_LOCK] & 1):
                last_req = int(rs)
                code, msg = _handle_request(hal, i, req)
                raw = msg.encode()[: L.ACK_BYTES - 1]
                ack[: len(raw)] = np.frombuffer(raw, np.uint8)
                ack[len(raw)] = 0
                i[L.FAULT_ACK_CODE] = code
                i[L.FAULT_ACK_SEQ] = last_req
            t = now()
            if t < nxt:
                time.sleep(nxt - t)
                nxt += dt
            else:  # late: keep the grid, skip the missed slots
                nxt += dt * (1 + int((t - nxt) / dt))
        return 0
    finally:
        i[L.READY] = 2
        for s, h in prev.items():
            signal.signal(s, h)
        f = i = req = ack = None  # drop the views so the mapping can close
        seg.close()
        seg.unlink()


def _handle_request(hal: SimHal, i: np.ndarray, req: np.ndarray) -> tuple[int, str]:
    L = TwinLayout
    try:
        d = json.loads(bytes(req).split(b"\0", 1)[0].decode())
        op, name, kw = d["op"], d.get("name"), dict(d.get("kw") or {})
        if op == "inject":
            kw = check_fault(name, kw)  # whoever wrote the request, nothing unchecked runs
            if name == "read_error":
                i[L.READ_ERR] = int(kw.get("count", -1))
            elif name == "write_error":
                i[L.WRITE_ERR] = int(kw.get("count", -1))
            else:
                hal.inject(name, **kw)
            return 0, f"fault {name!r} injected"
        if op == "clear":
            if name is not None and name not in FAULT_NAMES:
                raise ValueError(f"unknown fault {name!r}; known: {', '.join(FAULT_NAMES)}")
            if name in (None, "read_error"):
                i[L.READ_ERR] = 0
            if name in (None, "write_error"):
                i[L.WRITE_ERR] = 0
            if name not in ("read_error", "write_error"):
                hal.clear_faults(name)
            return 0, "faults cleared" if name is None else f"fault {name!r} cleared"
        raise ValueError(f"unknown request {op!r}")
    except Exception as exc:  # noqa: BLE001 - any bad request is answered, never fatal
        return 1, f"{type(exc).__name__}: {exc}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pam_rt.twin.process",
                                description="run the twin in real time behind shared memory")
    p.add_argument("--config", required=True, help="daemon configuration (config/sim.yaml)")
    p.add_argument("--shm-prefix", required=True, help="the daemon's shared-memory prefix")
    p.add_argument("--substep-us", type=float, default=DEFAULT_SUBSTEP_US,
                   help="inner loop period, us (default %(default)s)")
    args = p.parse_args(argv)
    if not 50.0 <= args.substep_us <= 5000.0:
        print("error: --substep-us must be within 50..5000", file=sys.stderr)
        return 2
    try:
        settings = load_settings(args.config)
    except Exception as exc:  # noqa: BLE001 - one clear line
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return run(settings, args.shm_prefix, args.substep_us)


if __name__ == "__main__":
    sys.exit(main())
