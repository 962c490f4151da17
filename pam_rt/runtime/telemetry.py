"""What the control loop reports to the manager: a telemetry record every tick, the
status block on changes and every ``loop.status_every_ticks``.

Both go through preallocated staging buffers of :mod:`pam_rt.runtime.shm` with one
``struct.pack_into`` each: nothing here allocates per tick except the status' reason
text, written only when the state or the fault changes. Timing percentiles are not
computed here: the status block's shared histograms are counted by the executor and
summed by the readers.

Record flags: :data:`FLAG_SATURATED` (the outer loop's pressure demand is clamped),
:data:`FLAG_OVERRUN` (this tick missed a deadline).
"""

from __future__ import annotations

import math
import os
import time

from pam_rt.runtime.loop import FixedRateExecutor
from pam_rt.runtime.rt import RtReport
from pam_rt.runtime.shm import (
    ST,
    STATUS_LIVE,
    TLM_HEAD,
    TLM_TAIL,
    TLM_TAIL_OFFSET,
    TLM_X,
    TLM_X_OFFSET,
    ShmSet,
    StatusBlock,
)
from pam_rt.runtime.supervisor import Fault, State, Supervisor

__all__ = ["Telemetry", "FLAG_SATURATED", "FLAG_OVERRUN", "publish_startup_failure",
           "publish_waiting_for_device"]

#: Telemetry flag bits.
FLAG_SATURATED = 1
FLAG_OVERRUN = 2

_pack_head = TLM_HEAD.pack_into
_pack_tail = TLM_TAIL.pack_into
_pack_x = TLM_X.pack_into
_pack_status = STATUS_LIVE.pack_into
_X_NAN = (math.nan,) * (TLM_X.size // 8)
#: The status fields of the twin inside the control process (virtual clock).
TWIN_FIELDS = ("twin_t", "twin_theta", "twin_omega", "twin_p", "twin_u_applied")
_TWIN_NAN = (math.nan,) * len(TWIN_FIELDS)


class Telemetry:
    """The loop's ring records and status publications.

    ``cascade`` as :class:`~pam_rt.runtime.control_loop.ControlLoop` takes it; its
    controller states go into each closed-loop record (``pack_states(buf, offset)``,
    else ``state_vector(x)`` into the ring's staging view). Angles rad, pressures bar,
    volts V, times s (timing fields us).
    """

    def __init__(
        self, shm: ShmSet, ex: FixedRateExecutor, sup: Supervisor, cascade, status_every: int
    ):
        self.ring = shm.ring
        self.status_block = shm.status
        self.ex = ex
        self.stats = ex.stats
        self._now = ex.clock.now
        self.sup = sup
        self.ref = sup.ref
        #: The HAL whose ``write_confirmed`` the status reports (set by the loop).
        self.hal = None
        self.set_cascade(cascade)
        self.status_every = status_every
        self._pid = os.getpid()
        self._wall0 = time.time()
        self._mono0 = time.monotonic()
        self._status_tick = 0
        self._last_state = -1
        self._last_fault_count = -1
        #: The twin in this process (``hal.twin``: a virtual-clock SimHal), else None.
        self.twin = None
        self._twin_hal = None

    def set_cascade(self, cascade) -> None:
        """Record ``cascade``'s signals and states from now on (a controller switch)."""
        self.cascade = cascade
        pack_states = getattr(cascade, "pack_states", None)
        if pack_states is None:  # a cascade without the fast path (tests, tools)
            x = self.ring.x

            def pack_states(buf, offset: int) -> None:  # noqa: ARG001 - x is a view of buf
                cascade.state_vector(x)

        self._pack_states = pack_states

    def begin(self, rate_hz: float, rt: RtReport) -> None:
        """The fields that stay for the run: pid, rate, start time, RT set-up."""
        st = self.status_block
        st.i8[ST["pid"]] = self._pid
        st.f8[ST["rate_hz"]] = rate_hz
        st.f8[ST["wall_started"]] = self._wall0
        st.i8[ST["rt_degraded"]] = 1 if rt.degraded else 0
        # a set-up not attempted (virtual clock flat out) is said there too, not degraded
        st.set_text("rt_reasons", "; ".join(rt.reasons) if rt.reasons else
                    (f"RT set-up not applied: {rt.skipped}" if rt.skipped else ""))

    def record(self, t: float, theta: float, p: float, u: float, v_p: float, v_a: float) -> None:
        """This tick's ring record: loop time ``t``, measured ``theta``, ``p``, the
        valve voltage ``u`` written, the raw transducer volts."""
        now = self._now()
        ex = self.ex
        # this tick missed a deadline: it skipped slots, or is already past the next one
        flags = FLAG_OVERRUN if (ex.missed or now > ex.next) else 0
        sup = self.sup
        ring = self.ring
        buf = ring.stage_buf
        if sup.closed_loop:
            casc = self.cascade
            if casc.saturated:
                flags |= FLAG_SATURATED
            pd, om, uff = casc.p_demand, casc.omega_est, casc.u_ff
            # its own slots only: the ones after them stay NaN (the ring's staging record
            # starts NaN there, and the open-loop branch writes NaN)
            self._pack_states(buf, TLM_X_OFFSET)
        else:
            pd = om = uff = math.nan
            _pack_x(buf, TLM_X_OFFSET, *_X_NAN)
        ref = self.ref
        _pack_head(buf, 0, ex.tick, t, sup.state, sup.fault_code, flags,
                   ref.r, ref.rd, ref.rdd, theta, om, p, pd, u, uff, v_p, v_a)
        st = self.stats
        _pack_tail(buf, TLM_TAIL_OFFSET, st.lateness.last, (now - ex.wake) * 1e6, st.period.last)
        ring.commit()

    def status_tick(self, t: float, theta: float, p: float, u: float) -> None:
        """End of a tick: the status on a change of state or fault (with the reason
        text), else every ``status_every`` ticks."""
        sup = self.sup
        if sup.state != self._last_state or sup.fault_count != self._last_fault_count:
            self.publish_change(t, theta, p, u)
        else:
            self._status_tick += 1
            if self._status_tick >= self.status_every:
                self._status_tick = 0
                self.publish_status(t, theta, p, u)

    def publish_change(self, t: float, theta: float, p: float, u: float) -> None:
        """The status with the fault reason text (set, or cleared by RESET)."""
        sup = self.sup
        self.status_block.set_text("fault_reason", sup.fault_reason)
        self._last_fault_count = sup.fault_count
        self._last_state = sup.state
        self.publish_status(t, theta, p, u)

    def publish_status(self, t: float, theta: float, p: float, u: float) -> None:
        """The live status at loop time ``t`` (timing maxima and counters, state)."""
        sup = self.sup
        ref = self.ref
        st = self.stats
        sb = self.status_block
        # percentiles: StatusBlock.read computes them from the shared histograms
        _pack_status(sb.stage_buf, 0, sup.state, sup.fault_code, self.ex.tick, t,
                     self._wall0 + (time.monotonic() - self._mono0),
                     st.period.last, st.period.max, st.lateness.last, st.lateness.max,
                     st.exec.last, st.exec.max, st.overruns, st.consecutive_overruns,
                     st.missed_slots, self.ring.overflows, ref.traj_elapsed,
                     ref.traj_duration, theta, p, u, ref.r,
                     1 if self.hal is not None and self.hal.write_confirmed else 0,
                     st.io_read.last, st.io_read.max, st.io_write.last, st.io_write.max,
                     st.largest_gap_s, *self._twin_fields())
        sb.publish()

    def _twin_fields(self) -> tuple[float, float, float, float, float]:
        """The in-process twin's plant time, angle, velocity, pressure and applied valve
        voltage (what the status shows of the simulated rig), NaN without one."""
        tw = self.twin
        if tw is None:
            return _TWIN_NAN
        return (tw.t, tw.theta, tw.omega, tw.p_bar, self._twin_hal.applied_volts)

    def watch_twin(self, hal) -> None:
        """Report the twin of ``hal`` in the status, if it has one in this process."""
        tw = getattr(hal, "twin", None)
        if tw is not None and hasattr(hal, "applied_volts"):
            self.twin, self._twin_hal = tw, hal


def publish_startup_failure(status: StatusBlock, reason: str) -> None:
    """A control process that could not start: FAULT / STARTUP with ``reason``."""
    status.i8[ST["state"]] = State.FAULT
    status.i8[ST["fault"]] = Fault.STARTUP
    status.i8[ST["pid"]] = os.getpid()
    for name in TWIN_FIELDS:  # no twin runs in a process that could not start
        status.f8[ST[name]] = math.nan
    status.set_text("fault_reason", reason)
    status.publish()


def publish_waiting_for_device(status: StatusBlock, reason: str) -> None:
    """A control process whose HAL waits for its device at start-up: WAITING_FOR_DEVICE,
    no fault, ``reason`` (what it waits for, how long) in the reason text."""
    status.i8[ST["state"]] = State.WAITING_FOR_DEVICE
    status.i8[ST["fault"]] = Fault.NONE
    status.i8[ST["pid"]] = os.getpid()
    status.set_text("fault_reason", reason)
    status.publish()
