"""The control process: ``python -m pam_rt.runtime.controlproc --config FILE --shm-prefix P``.

Started by the daemon. It loads the settings and the calibration, attaches to the
manager's shared memory (ring, mailbox, status; :mod:`pam_rt.runtime.shm`), builds the
HAL (:func:`build_hal`: ``hal.backend`` and ``hal.sim.clock``: sim + virtual ->
in-process :class:`SimHal` in lockstep; sim + realtime -> :class:`RemoteSimHal` on the
twin process; daqmx -> :class:`DaqmxHal`) and opens it (DAQmx: waiting up to
``hal.daqmx.open_retry_s`` for a chassis still enumerating, WAITING_FOR_DEVICE in the
status meanwhile), writes the safe voltage, applies the RT set-up and runs the
:class:`~pam_rt.runtime.control_loop.ControlLoop` until SIGTERM / SIGINT or SHUTDOWN.

Exit codes: :data:`EXIT_OK` (clean stop), :data:`EXIT_STARTUP` (could not start: one
line on stderr and FAULT / STARTUP in the status), :data:`EXIT_CRASH` (the loop died of
an exception). The valve is at its safe voltage on every way out.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys

from pam_rt.hal.base import Hal, HalError
from pam_rt.model.params import PlantParams, load_plant
from pam_rt.runtime.control_loop import (
    EXIT_CRASH,
    EXIT_OK,
    EXIT_STARTUP,
    ControlLoop,
    StopRequest,
)
from pam_rt.runtime.loop import MonotonicClock, VirtualClock
from pam_rt.runtime.rt import RtReport, apply_rt, revert_rt, rt_skip_reason
from pam_rt.runtime.shm import ShmSet
from pam_rt.runtime.telemetry import publish_startup_failure, publish_waiting_for_device
from pam_rt.settings import Settings, load_settings

__all__ = ["build_hal", "main", "EXIT_OK", "EXIT_STARTUP", "EXIT_CRASH"]


def build_hal(settings: Settings, plant: PlantParams, prefix: str | None = None) -> Hal:
    """The HAL the configuration asks for (not opened).

    Only the backend asked for is imported (DAQmx needs the nidaqmx package).
    """
    hs = settings.hal
    if hs.backend == "sim":
        if hs.sim.clock == "realtime":
            if not prefix:
                raise HalError("hal.sim.clock realtime needs the twin process (--shm-prefix)")
            from pam_rt.hal.sim_remote import RemoteSimHal

            v = plant.valve
            return RemoteSimHal(prefix, v.safe_voltage_V, v.command.min_V, v.command.max_V,
                                io=hs.sim.io, frozen_wait_s=hs.sim.frozen_twin_wait_s,
                                frozen_after_s=hs.sim.frozen_twin_after_s)
        from pam_rt.hal.sim import SimHal

        return SimHal(plant, hs.sim, settings.period_s)
    from pam_rt.hal.daqmx import DaqmxHal

    return DaqmxHal(hs.daqmx, plant.valve)


def _on_signal(signum, frame) -> None:  # noqa: ARG001
    StopRequest.requested = True



def _log(msg: str) -> None:
    print(f"pam-rt control[{os.getpid()}]: {msg}", file=sys.stderr, flush=True)


def _waiting(shm: ShmSet, settings: Settings):
    """The HAL's ``on_wait``: one line and WAITING_FOR_DEVICE in the status."""
    ds = settings.hal.daqmx

    def on_wait(err: HalError) -> None:
        why = (f"waiting up to {ds.open_retry_s:g} s (hal.daqmx.open_retry_s) for "
               f"{ds.chassis}: {err}")
        _log(why)
        publish_waiting_for_device(shm.status, why)

    return on_wait


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pam_rt.runtime.controlproc",
                                 description="the pam-rt control process (started by the daemon)")
    ap.add_argument("--config", required=True, help="daemon configuration file")
    ap.add_argument("--shm-prefix", required=True, help="the manager's shared-memory prefix")
    ap.add_argument("--attach-timeout", type=float, default=10.0,
                    help="wait this long for the shared memory / twin process, s")
    ap.add_argument("--no-rt", action="store_true", help="skip the RT set-up (tests)")
    ap.add_argument("--controller", metavar="FILE",
                    help="controller file instead of control.controller (the manager's "
                         "`controller load` outlives a restarted control process)")
    args = ap.parse_args(argv)

    StopRequest.requested = False
    prev = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    hal: Hal | None = None
    shm: ShmSet | None = None
    rt: RtReport | None = None
    try:
        try:
            settings = load_settings(args.config)
            if args.controller:
                settings = dataclasses.replace(settings, control=dataclasses.replace(
                    settings.control, controller=args.controller))
            plant = load_plant(settings.calibration_dir)
            # the shared memory first: the status can say what the HAL waits for
            shm = ShmSet.attach(args.shm_prefix, timeout_s=args.attach_timeout)
            hal = build_hal(settings, plant, args.shm_prefix)
            if hasattr(hal, "attach_timeout_s"):
                hal.attach_timeout_s = args.attach_timeout
            if hasattr(hal, "on_wait"):
                hal.on_wait = _waiting(shm, settings)
            # writes the safe voltage; DAQmx waits for a chassis still enumerating
            getattr(hal, "open_at_startup", hal.open)()
            hal.write_safe()
            virtual = settings.hal.backend == "sim" and settings.hal.sim.clock == "virtual"
            clock = VirtualClock() if virtual else MonotonicClock()
            loop = ControlLoop(settings, plant, hal, shm, clock, pace=True)
        except Exception as exc:  # noqa: BLE001 - one line, safe output, exit 1
            _log(f"cannot start: {exc}")
            if shm is not None:
                try:
                    publish_startup_failure(shm.status, f"cannot start: {exc}")
                except Exception:  # noqa: BLE001
                    pass
            return EXIT_STARTUP
        # a paced virtual loop sleeps between ticks like the rig's: FIFO keeps its wall
        # time under load; a flat-out one would starve its CPU (rt_skip_reason)
        why = "--no-rt" if args.no_rt else rt_skip_reason(virtual, settings.loop.virtual_speed)
        if why is not None:
            rt = RtReport(degraded=False, reasons=[], skipped=why)
            _log(f"RT set-up not applied: {why}")
        else:
            try:
                rt = apply_rt(settings.rt)
            except Exception as exc:  # noqa: BLE001 - RtError with lock_required
                _log(str(exc))
                return EXIT_STARTUP
        loop.rt = rt
        _log(f"loop at {settings.loop.rate_hz:g} Hz on {hal.name}"
             f"{' (virtual clock)' if virtual else ''}, shm {args.shm_prefix}")
        rc = loop.run()
        _log(f"loop ended after {loop.ex.tick + 1} ticks: {loop.sup.state.name}, "
             f"{loop.stats.overruns} overruns")
        return rc
    finally:
        if hal is not None:
            hal.write_safe()
            try:
                hal.close()
            except Exception:  # noqa: BLE001 - the safe write above is what matters
                pass
        if rt is not None:
            revert_rt(rt)
        if shm is not None:
            shm.close()
        for s, h in prev.items():
            signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
