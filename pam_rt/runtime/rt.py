"""Real-time set-up of the control process: SCHED_FIFO, mlockall, CPU affinity, gc.

:func:`apply_rt` is called once, after everything the loop needs is built and just before
the loop starts. What the OS refuses is reported (``RtReport.degraded`` with reasons,
printed on stderr, which systemd puts in the journal, and published in the status block);
it is fatal only with ``lock_required: true``. :func:`revert_rt` undoes it for callers
that keep running afterwards (benchmarks, tests).

Why each measure is there: SCHED_FIFO is what holds the loop's deadlines under load,
mlockall keeps page faults out of a tick, a frozen and disabled gc keeps collections out
of it, and a held /dev/cpu_dma_latency keeps the CPUs out of deep idle states
(measurements: docs/realtime.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import struct
import sys
from dataclasses import dataclass, field

from pam_rt.settings import RtSettings

__all__ = ["RtReport", "RtError", "apply_rt", "revert_rt", "keep_off_cpu", "rt_skip_reason",
           "MAX_FIFO_VIRTUAL_SPEED"]

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29
#: Timer slack for the loop thread, ns (the kernel default is 50 us; FIFO ignores it).
_TIMERSLACK_NS = 1
#: PM QoS device: while held open with a value written, CPUs stay out of idle states
#: whose exit latency exceeds it.
_DMA_LATENCY_DEV = "/dev/cpu_dma_latency"


#: Fastest ``loop.virtual_speed`` at which a virtual-clock loop still gets SCHED_FIFO. The
#: paced loop sleeps whenever it is 2 ms of plant time ahead of ``speed`` x real time; a
#: warm virtual tick (plant included) costs about 30 us of a 1 ms period, so at 10x it is
#: busy about a third of the time and sleeps the rest. Faster, it would rarely sleep, and
#: a FIFO task that never sleeps starves everything else on its CPU (until the kernel's
#: RT throttling at 95 %).
MAX_FIFO_VIRTUAL_SPEED = 10.0


def rt_skip_reason(virtual: bool, virtual_speed: float) -> str | None:
    """Why the control process must stay on the default scheduler, or None to apply the
    RT set-up (``rt:``).

    Real time: always applied. Virtual clock (``hal.sim.clock: virtual``): applied when
    the loop is paced (``0 < loop.virtual_speed <= MAX_FIFO_VIRTUAL_SPEED``): it sleeps
    between ticks as on the rig, and without FIFO a CPU hog makes it lose wall time
    (measured: a 60 s demo took 127-180 s with a CPU hog on each CPU). Flat out
    (``virtual_speed: 0``) it never sleeps: a FIFO loop would starve its CPU.
    """
    if not virtual:
        return None
    if virtual_speed <= 0.0:
        return "virtual clock flat out (loop.virtual_speed 0): a FIFO loop would starve its CPU"
    if virtual_speed > MAX_FIFO_VIRTUAL_SPEED:
        return (f"virtual clock at {virtual_speed:g}x real time (loop.virtual_speed > "
                f"{MAX_FIFO_VIRTUAL_SPEED:g}): too fast to sleep between ticks, a FIFO loop "
                "would starve its CPU")
    return None


class RtError(RuntimeError):
    """RT set-up was refused and ``lock_required`` is set."""


@dataclass
class RtReport:
    """What :func:`apply_rt` achieved."""

    degraded: bool = False
    reasons: list[str] = field(default_factory=list)
    fifo: bool = False
    priority: int = 0
    mlock: bool = False
    affinity: list[int] | None = None
    gc_frozen: bool = False
    #: /dev/cpu_dma_latency held at this value (us), None if not.
    dma_latency_us: int | None = None
    #: Why the set-up was not attempted at all (not a refusal: not degraded), else "".
    skipped: str = ""
    #: For revert_rt.
    _old_policy: int | None = None
    _old_param: int = 0
    _old_affinity: set[int] | None = None
    _dma_fd: int | None = None

    def summary(self) -> str:
        if self.skipped:
            return f"not applied: {self.skipped}"
        parts = [
            f"SCHED_FIFO {self.priority}" if self.fifo else "default scheduler",
            "mlockall" if self.mlock else "memory not locked",
            f"CPU {','.join(map(str, self.affinity))}" if self.affinity else "any CPU",
        ]
        if self.dma_latency_us is not None:
            parts.append(f"cpu_dma_latency {self.dma_latency_us} us")
        s = ", ".join(parts)
        if self.degraded:
            s += " -- DEGRADED: " + "; ".join(self.reasons)
        return s

    def as_dict(self) -> dict:
        return {
            "degraded": self.degraded,
            "reasons": list(self.reasons),
            "fifo": self.fifo,
            "priority": self.priority,
            "mlock": self.mlock,
            "affinity": self.affinity,
            "gc_frozen": self.gc_frozen,
            "dma_latency_us": self.dma_latency_us,
            "skipped": self.skipped,
        }


def keep_off_cpu(cpu: int | None) -> set[int] | None:
    """Restrict this process to every CPU but the control loop's (``rt.cpu``).

    For the processes beside the loop (the manager, the twin, a benchmark's drain): run on
    the loop's CPU while it sleeps, they refill its caches with their own data and the
    loop's next tick runs slower (docs/realtime.md).
    Best effort; returns the previous mask if it changed (to restore), else None.
    Children inherit the mask, and the control process sets its own (a later
    ``sched_setaffinity`` is not bound by the inherited one).
    """
    if cpu is None:
        return None
    try:
        old = os.sched_getaffinity(0)
        others = old - {cpu}
        if not others or cpu not in old:
            return None
        os.sched_setaffinity(0, others)
        return old
    except OSError:
        return None


def _libc():
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def apply_rt(settings: RtSettings, *, announce: bool = True) -> RtReport:
    """Apply the RT settings to the calling process; see the module docstring.

    Raises :class:`RtError` if something was refused and ``settings.lock_required``.
    """
    rep = RtReport()
    try:
        libc = _libc()
    except OSError as exc:  # pragma: no cover - no libc
        libc = None
        rep.reasons.append(f"libc not loadable: {exc}")

    if libc is not None:
        try:
            libc.prctl(_PR_SET_TIMERSLACK, _TIMERSLACK_NS, 0, 0, 0)
        except Exception:  # noqa: BLE001 - slack is a nicety
            pass

    if settings.cpu is not None:
        try:
            rep._old_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {settings.cpu})
            rep.affinity = sorted(os.sched_getaffinity(0))
        except (OSError, ValueError) as exc:
            rep.reasons.append(f"CPU affinity {settings.cpu} refused: {exc}")

    if settings.mlock:
        if libc is not None:
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
                rep.mlock = True
            else:
                err = ctypes.get_errno()
                rep.reasons.append(
                    f"mlockall refused: {os.strerror(err)} (raise LimitMEMLOCK / ulimit -l)"
                )

    if settings.priority > 0:
        try:
            rep._old_policy = os.sched_getscheduler(0)
            rep._old_param = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
            rep.fifo = True
            rep.priority = settings.priority
        except (PermissionError, OSError) as exc:
            rep._old_policy = None
            rep.reasons.append(
                f"SCHED_FIFO {settings.priority} refused: {exc.strerror or exc} "
                "(raise LimitRTPRIO / ulimit -r)"
            )

    if settings.cpu_dma_latency_us is not None:
        # the request holds only while the file stays open: keep the fd for the run
        try:
            fd = os.open(_DMA_LATENCY_DEV, os.O_WRONLY)
            try:
                os.write(fd, struct.pack("<i", settings.cpu_dma_latency_us))
            except OSError:
                os.close(fd)
                raise
            rep._dma_fd = fd
            rep.dma_latency_us = settings.cpu_dma_latency_us
        except OSError as exc:
            rep.reasons.append(
                f"{_DMA_LATENCY_DEV} refused: {exc.strerror or exc} (udev rule in systemd/)"
            )

    if settings.gc_freeze:
        gc.collect()
        gc.freeze()
        gc.disable()
        rep.gc_frozen = True

    rep.degraded = bool(rep.reasons)
    if announce:
        level = "WARNING" if rep.degraded else "info"
        print(f"pam-rt control[{os.getpid()}] {level}: RT {rep.summary()}", file=sys.stderr)
    if rep.degraded and settings.lock_required:
        revert_rt(rep)
        raise RtError("real-time set-up refused (rt.lock_required): " + "; ".join(rep.reasons))
    return rep


def revert_rt(rep: RtReport) -> None:
    """Undo :func:`apply_rt` (scheduler, memory lock, affinity, gc) as far as possible."""
    if rep.fifo and rep._old_policy is not None:
        try:
            os.sched_setscheduler(0, rep._old_policy, os.sched_param(rep._old_param))
        except OSError:
            pass
        rep.fifo = False
    if rep.mlock:
        try:
            _libc().munlockall()
        except OSError:
            pass
        rep.mlock = False
    if rep._old_affinity is not None:
        try:
            os.sched_setaffinity(0, rep._old_affinity)
        except OSError:
            pass
    if rep._dma_fd is not None:
        try:
            os.close(rep._dma_fd)
        except OSError:
            pass
        rep._dma_fd = None
        rep.dma_latency_us = None
    if rep.gc_frozen:
        gc.enable()
        gc.unfreeze()
        rep.gc_frozen = False
