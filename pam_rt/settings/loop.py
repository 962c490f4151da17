"""The ``loop:`` section: the fixed-rate executor, its timing policy and telemetry sizes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pam_rt.config import spec

#: Largest spin_us as a fraction of the loop period (see LoopSettings.__post_init__).
SPIN_MAX_DUTY = 0.7


@dataclass(frozen=True)
class LoopSettings:
    """The fixed-rate executor and its timing policy."""

    #: Loop rate, Hz. The controller's sample time must equal 1/rate_hz.
    rate_hz: float = spec(default=1000.0, ge=10.0, le=10000.0)
    #: Sleep until this long before each deadline, then busy-wait (0 = pure sleep), us.
    spin_us: float = spec(default=0.0, ge=0.0, le=2000.0)
    #: What happens after a late wake-up: "skip" drops the missed slots (counted) and
    #: keeps the deadline grid; the loop never runs ticks back to back to catch up.
    late_policy: Literal["skip"] = "skip"
    #: This many consecutive overruns (a tick missed its next deadline) -> safe stop.
    overrun_budget: int = spec(default=5, ge=1, le=100000)
    #: Longest interval between two served deadlines the controller may integrate over
    #: (skipped slots included) while it controls: a longer stall latches FAULT
    #: TIMING_GAP instead of extrapolating the control laws over it, s.
    max_gap_s: float = spec(default=0.25, gt=0.0, le=60.0)
    #: Start-up grace: overruns in the first grace_s after the loop starts are counted
    #: but do not consume the budget (page faults, cache warm-up), s.
    grace_s: float = spec(default=1.0, ge=0.0, le=60.0)
    #: Telemetry ring capacity, records (one per tick; 65536 = 65 s at 1 kHz).
    ring_capacity: int = spec(default=65536, ge=16, le=1 << 24)
    #: Timing histograms: bin width (us) and number of bins (values above land in the
    #: last bin; the exact max is kept separately).
    hist_bin_us: float = spec(default=1.0, gt=0.0, le=1000.0)
    hist_bins: int = spec(default=5000, ge=100, le=200000)
    #: The status block is refreshed every this many ticks (and on every state change).
    status_every_ticks: int = spec(default=10, ge=1, le=100000)
    #: Virtual clock only (hal.sim.clock: virtual in the daemon): run at this multiple of
    #: real time; 0 = as fast as the CPU allows. The loop then also waits for the
    #: manager to drain the telemetry ring rather than lose records.
    #: Paced (0 < speed <= rt.MAX_FIFO_VIRTUAL_SPEED) it takes the rt: set-up as in real
    #: time; flat out it stays on the default scheduler (pam_rt.runtime.rt.rt_skip_reason).
    virtual_speed: float = spec(default=1.0, ge=0.0, le=1000.0)

    def __post_init__(self) -> None:
        period_us = 1e6 / self.rate_hz
        if self.max_gap_s * 1e6 <= period_us:
            raise ValueError(
                f"max_gap_s must be more than one period ({period_us / 1e6:g} s), got "
                f"{self.max_gap_s:g}: every tick would be a timing gap"
            )
        if self.spin_us > SPIN_MAX_DUTY * period_us:
            # a FIFO task busy more than sched_rt_runtime_us/sched_rt_period_us (95 %) of
            # the time is throttled by the kernel for the rest of each second
            # (docs/realtime.md)
            raise ValueError(
                f"spin_us must be <= {SPIN_MAX_DUTY:g} x the period ({period_us:g} us), got "
                f"{self.spin_us:g}: a busier SCHED_FIFO loop is throttled by the kernel"
            )
