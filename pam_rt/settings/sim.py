"""The ``hal.sim:`` section: the simulated rig (the twin as a HAL backend)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pam_rt.config import spec
from pam_rt.model.perturb import Perturb


@dataclass(frozen=True)
class IoLatency:
    """The time one simulated I/O call (a read or a write) takes, as a USB round trip.

    Each call takes ``fixed_us`` plus a jitter drawn from ``jitter`` (``exponential``:
    mean ``jitter_us``; ``uniform``: 0..``jitter_us``; ``none``), plus, now and then, a
    stall of ``stall_us``: stalls arrive at random (a Poisson process in wall time) at
    ``stall_rate_hz`` per second. The defaults are a USB 2.0 high-speed command/response
    (docs/realtime.md, "Simulated USB I/O").
    """

    fixed_us: float = spec(default=250.0, ge=0.0, le=100000.0)
    jitter: Literal["none", "uniform", "exponential"] = "exponential"
    jitter_us: float = spec(default=100.0, ge=0.0, le=100000.0)
    stall_rate_hz: float = spec(default=0.2, ge=0.0, le=1000.0)
    stall_us: float = spec(default=3000.0, ge=0.0, le=1000000.0)


@dataclass(frozen=True)
class IoSettings:
    """``hal.sim.io``: simulated I/O time of the control process's reads and writes.

    Off by default. When on, every ``read`` and ``write`` of the control process's HAL
    blocks for a time drawn from ``read`` / ``write`` (:mod:`pam_rt.hal.sim_io`): the
    real-time twin's sample is taken and the valve command applied halfway through the
    call; in lockstep (virtual clock) the call costs wall time only. ``seed`` makes the
    draws repeatable; the waits sleep, then busy-wait their last ``spin_us``.
    """

    enabled: bool = False
    seed: int = 0
    read: IoLatency = spec(default_factory=IoLatency)
    write: IoLatency = spec(default_factory=IoLatency)
    spin_us: float = spec(default=200.0, ge=0.0, le=10000.0)


@dataclass(frozen=True)
class SimSettings:
    """The ``hal.sim:`` section of a configuration file."""

    clock: Literal["virtual", "realtime"] = "virtual"
    #: Seed of the sensor noise (the plant itself is deterministic).
    seed: int = 0
    #: Initial joint angle [rad]; the joint starts at rest at its static pressure.
    initial_angle_rad: float = spec(default=0.0, ge=-0.1, le=1.7)
    #: Deviations of the simulated rig from its calibration.
    perturb: Perturb = spec(default_factory=Perturb)
    #: Longest integrator substep [s]; 1 ms is accurate at 1 kHz (twin.plant docstring).
    max_substep_s: float = spec(default=1e-3, gt=0.0, le=0.01)
    #: Realtime clock: the most plant time one read may advance [s] (a stalled process
    #: does not make the twin integrate a huge step).
    max_advance_s: float = spec(default=0.1, gt=0.0, le=10.0)
    #: Simulated USB I/O time of the control process's reads and writes (off by default).
    io: IoSettings = spec(default_factory=IoSettings)
    #: Realtime clock: SCHED_FIFO priority of the twin process (1..98; 0 = the default
    #: scheduler). It plays the rig's hardware, which no scheduler pauses: with FIFO a CPU
    #: hog cannot starve it. Below ``rt.priority`` (checked); it runs off ``rt.cpu``.
    priority: int = spec(default=70, ge=0, le=98)
    #: Realtime clock: a control-process read that finds the twin process not stepping
    #: (frozen by the host: a VM stalls a vCPU for ~100 ms now and then) waits up to this
    #: long for its next sample, as a read of the rig's hardware blocks rather than return
    #: an old sample; the loop then sees a stalled tick, not frozen inputs. 0 = never
    #: wait. Below ``loop.max_gap_s`` (checked), s.
    frozen_twin_wait_s: float = spec(default=0.15, ge=0.0, le=10.0)
    #: Realtime clock: the twin counts as frozen once its sample is this old (and at least
    #: 3 of its steps), s. A shorter hiccup (a busy host delays the twin by 1-5 ms) only
    #: makes the sample that much older, as a sensor's latency, and costs the loop
    #: nothing; waiting for it would make every hiccup an overrun (measured: FAULT
    #: OVERRUN in a loaded demo). Below ``safety.stale_input_s`` (checked).
    frozen_twin_after_s: float = spec(default=0.005, gt=0.0, le=10.0)
