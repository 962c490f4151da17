"""The measuring parts of ``pam-rt bench loop``: the interleaved real-time run, the ring's
drain process, the warm (back-to-back) run in lockstep, and what they report.

Interleaving: one :class:`~pam_rt.runtime.loop.FixedRateExecutor` grid (the control
loop's) serves alternating blocks of full ticks and empty ticks, so both kinds of tick
see the same host, and no block boundary skips a slot. During an empty block the
executor counts into its own :class:`~pam_rt.runtime.loop.TimingStats`; the control loop
does not run (the twin holds the last valve command, as the NI 9269 would).
"""

from __future__ import annotations

import math
import time

import numpy as np

from pam_rt.hal.sim_io import describe
from pam_rt.runtime.loop import PhaseStats, TimingStats

__all__ = ["drain_main", "run_interleaved", "WarmBursts", "io_summary"]

#: Angle the loop holds during the runs, rad.
HOLD_ANGLE_RAD = 0.5
#: Ticks of the back-to-back (warm-cache) run, over all its bursts, and how many are
#: discarded first (the hold settling).
WARM_TICKS = 3000
WARM_DISCARD = 200
#: Ticks discarded at the start of each warm burst: they follow a sleep (cold caches).
BURST_DISCARD = 3
#: Longest warm burst, s: the twin process holds the last valve command meanwhile (as in
#: an empty block), and with simulated I/O a lockstep tick costs its round trips in wall
#: time (about 0.7 ms), so a burst is cut short rather than leave the plant uncontrolled
#: (measured: a 0.4 s burst after a 0.1 s empty block let the muscle fill to 6 bar).
BURST_MAX_S = 0.1


def _hist_samples(ph: PhaseStats) -> np.ndarray:
    """The phase's samples as their bins' centres, s (offline: expands the histogram)."""
    edges, counts = ph.histogram()
    return np.repeat(edges - 0.5 * ph.hist_bin_us, counts) * 1e-6


def io_summary(st: TimingStats, seconds: float, hal) -> dict:
    """The tick's read and write calls described as the I/O model is (fixed part,
    jitter, stalls; :func:`pam_rt.hal.sim_io.describe`), next to the stalls the
    simulated I/O model drew (None: no model)."""
    io = getattr(hal, "io", None)
    out = {}
    for name, ph, ch in (("read", st.io_read, io and io.read), ("write", st.io_write,
                                                                 io and io.write)):
        d = describe(_hist_samples(ph), seconds)
        d["model_stalls"] = None if ch is None else ch.stalls
        out[name] = d
    out["model"] = io is not None
    return out


def drain_main(name: str, interval_s: float, stop, conn, loop_cpu=None, ready=None) -> None:
    """The manager's side: drain the ring periodically, check continuity. Sets ``ready``
    once attached. A *gap* is a record whose tick does not follow the previous one (the
    empty blocks make one each)."""
    from pam_rt.runtime.rt import keep_off_cpu

    keep_off_cpu(loop_cpu)  # as the manager does

    from pam_rt.runtime.shm import TELEMETRY_DTYPE, TelemetryRing

    ring = TelemetryRing.attach(name, timeout_s=10.0)
    buf = np.empty(8192, TELEMETRY_DTYPE)
    if ready is not None:
        ready.set()
    n = 0
    gaps = 0
    last = -1
    max_batch = 0
    fault_ticks = 0  # records of ticks with a fault latched (not the closed-loop tick)
    overrun_ticks: list[int] = []
    run = max_run = 0  # consecutive overrun ticks (a gap in the ticks ends a run)
    while True:
        stopping = stop.is_set()
        while True:
            k = ring.read_into(buf)
            if k == 0:
                break
            ticks = buf["tick"][:k]
            last_before = last
            if last >= 0 and int(ticks[0]) != last + 1:
                gaps += 1
            gaps += int(np.count_nonzero(np.diff(ticks) != 1))
            last = int(ticks[k - 1])
            if len(overrun_ticks) < 50:
                late = ticks[(buf["flags"][:k] & 2) != 0]
                overrun_ticks.extend(int(x) for x in late[: 50 - len(overrun_ticks)])
            fault_ticks += int(np.count_nonzero(buf["fault"][:k]))
            run, max_run = _overrun_runs(ticks, (buf["flags"][:k] & 2) != 0, last_before,
                                         run, max_run)
            n += k
            max_batch = max(max_batch, k)
        if stopping:
            break
        time.sleep(interval_s)
    conn.send({"records": n, "gaps": gaps, "overflows": ring.overflows, "max_batch": max_batch,
               "overrun_ticks": overrun_ticks, "fault_ticks": fault_ticks,
               "max_consecutive_overruns": max_run})
    conn.close()
    ring.close()


class WarmBursts:
    """The full tick back to back (no sleep between ticks), in bursts between the
    real-time blocks: its execution time with warm caches, measured on the same host at
    the same moments as the real-time run's.

    Lockstep, in this process: a second control loop on a virtual clock against the twin
    in process (``hal.sim.clock: virtual``, with the configuration's simulated I/O time),
    so the plant advances one period per tick and the closed loop behaves as in real
    time. The twin's own work (its step and its sensor sample), which the twin process
    does in the real-time run, is timed and taken out of each tick (``plant_us``). The
    loop holds :data:`HOLD_ANGLE_RAD` from its first tick; its first :data:`WARM_DISCARD`
    ticks (the hold settling) and the first :data:`BURST_DISCARD` of each burst (they
    follow a sleep: cold) are discarded, and only closed-loop ticks are kept. A burst
    ends after :data:`BURST_MAX_S` even short of its ticks.
    """

    def __init__(self, settings, plant, cascade, bursts: int):
        import dataclasses
        import os
        import uuid

        from pam_rt.hal.sim import SimHal
        from pam_rt.runtime.control_loop import ControlLoop
        from pam_rt.runtime.loop import VirtualClock
        from pam_rt.runtime.shm import Cmd, ShmSet

        self.per_burst = max(BURST_DISCARD + 1, -(-WARM_TICKS // max(1, bursts)))
        n = self.per_burst * max(1, bursts) + WARM_DISCARD
        self.ns = np.zeros(n, np.int64)
        self.plant_ns = np.zeros(n, np.int64)
        self.keep = np.zeros(n, bool)
        self.n = 0
        self.bursts = 0
        sim = dataclasses.replace(settings.hal.sim, clock="virtual")
        self.hal = SimHal(plant, sim, settings.period_s)
        self.hal.open()
        self._in_plant = 0
        tw = self.hal.twin
        clock = time.perf_counter_ns

        def timed(fn):  # the twin's work (the twin process's, in real time) is timed apart
            def call(*a) -> None:
                t0 = clock()
                fn(*a)
                self._in_plant += clock() - t0
            return call

        tw.step = timed(tw.step)
        tw.sample_volts = timed(tw.sample_volts)
        self.shm = ShmSet.create(f"pambw_{os.getpid()}_{uuid.uuid4().hex[:6]}", settings.loop)
        self.loop = ControlLoop(settings, plant, self.hal, self.shm, VirtualClock(),
                                cascade=cascade)
        self.shm.mailbox.post(Cmd.HOLD, [HOLD_ANGLE_RAD])
        self.loop.start()
        # the hold settles first (as the real-time run's, which starts from rest too)
        self._run(WARM_DISCARD, discard=WARM_DISCARD)

    def _run(self, ticks: int, discard: int) -> None:
        clock = time.perf_counter_ns
        lp = self.loop
        i = self.n
        end = clock() + int(BURST_MAX_S * 1e9)
        for k in range(ticks):
            if k > discard and clock() > end:
                break
            self._in_plant = 0
            t0 = clock()
            lp.tick()
            self.ns[i] = clock() - t0 - self._in_plant
            self.plant_ns[i] = self._in_plant
            self.keep[i] = k >= discard and lp.sup.closed_loop
            i += 1
        self.n = i

    def burst(self) -> None:
        """One burst of :attr:`per_burst` ticks back to back."""
        self._run(self.per_burst, discard=BURST_DISCARD)
        self.bursts += 1

    def close(self) -> None:
        try:
            self.hal.close()
        finally:
            self.shm.close()

    def summary(self) -> dict:
        n = self.n
        keep = self.keep[:n]
        us = self.ns[:n][keep] / 1000.0
        pl = self.plant_ns[:n][keep] / 1000.0
        lp = self.loop
        out = {"ticks": n, "bursts": self.bursts, "per_burst": self.per_burst,
               "discarded": int(n - keep.sum()), "count": int(us.size),
               "end_state": lp.sup.state.name, "fault_reason": lp.sup.fault_reason,
               "plant_us": {"p50": float(np.percentile(pl, 50)) if pl.size else 0.0,
                            "p99": float(np.percentile(pl, 99)) if pl.size else 0.0}}
        if us.size == 0:
            return {"exec_us": {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}, **out}
        return {"exec_us": {"p50": float(np.percentile(us, 50)),
                            "p99": float(np.percentile(us, 99)),
                            "p999": float(np.percentile(us, 99.9)), "max": float(us.max())},
                **out}


def _skip_past(ex) -> None:
    """Re-anchor the executor's grid after the bench's own work (a warm burst): the slots
    it took are neither missed nor a gap, and no period spans it."""
    now = ex.clock.now()
    if now > ex.next - ex.period * 0.5:  # keep half a period for the wake-up
        k = int((now - ex.next) / ex.period) + 1
        ex.next += k * ex.period
        ex.slot += k
    ex.prev_wake = math.nan


def _overrun_runs(ticks: np.ndarray, over: np.ndarray, last: int, run: int,
                  max_run: int) -> tuple[int, int]:
    """Carry the run of consecutive overrun ticks over one batch of records (``last``:
    the tick before the batch, -1 none); a tick that does not follow its predecessor
    (an empty block between) starts a new run. Offline, in the drain process."""
    prev = last
    for t, o in zip(ticks.tolist(), over.tolist(), strict=True):
        if t != prev + 1:
            run = 0
        run = run + 1 if o else 0
        if run > max_run:
            max_run = run
        prev = t
    return run, max_run


def run_interleaved(loop, empty: TimingStats, block_ticks: int, blocks: int,
                    warm: WarmBursts | None = None) -> int:
    """Run ``blocks`` blocks of ``block_ticks`` full ticks of ``loop`` (a
    :class:`~pam_rt.runtime.control_loop.ControlLoop`, not started), each followed by as
    many empty ticks counted into ``empty`` and then, with ``warm``, one warm burst (off
    the grid: :func:`_skip_past`). Returns the loop's exit code (its safe output on every
    way out is :meth:`ControlLoop.run`'s)."""
    ex = loop.ex
    full = ex.stats
    n = [0]
    total = block_ticks * blocks

    def after_tick(lp) -> None:  # noqa: ARG001
        n[0] += 1
        if n[0] % block_ticks:
            return
        ex.stats = empty
        try:
            for _ in range(block_ticks):
                ex.wait()
                ex.done()
        finally:
            ex.stats = full
        if warm is not None:
            warm.burst()
            _skip_past(ex)

    return loop.run(ticks=total, on_tick=after_tick)
