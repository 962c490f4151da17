"""Top-level schema of a daemon configuration file (config/sim.yaml, config/rig.yaml).

One file describes one installation: where its calibration lives, the loop rate and
timing policy, real-time set-up, safety limits, the controller, the HAL backend and the
manager's socket. Every section is a frozen dataclass loaded by :mod:`pam_rt.config`;
sections owned by other areas (``control``, ``hal.sim``, ``hal.daqmx``, ``daemon``) are
imported from the modules that use them.

Units are in the key names; angles in rad (0 = horizontal, positive up), pressures in
bar gauge, times in s unless ``_us``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pam_rt import REPO_ROOT
from pam_rt.config import load, spec
from pam_rt.control.settings import ControlSettings
from pam_rt.daemon_settings import DaemonSettings
from pam_rt.hal.daqmx_settings import DaqmxSettings
from pam_rt.hal.sim import SimSettings

__all__ = [
    "LoopSettings",
    "RtSettings",
    "SafetySettings",
    "HalSettings",
    "Settings",
    "load_settings",
    "SimSettings",
]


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
    virtual_speed: float = spec(default=1.0, ge=0.0, le=1000.0)

    def __post_init__(self) -> None:
        period_us = 1e6 / self.rate_hz
        if self.spin_us > SPIN_MAX_DUTY * period_us:
            # a FIFO task busy more than sched_rt_runtime_us/sched_rt_period_us (95 %) of
            # the time is throttled by the kernel for the rest of each second (measured:
            # a 52 ms stall per second with spin_us 990 at 1 kHz)
            raise ValueError(
                f"spin_us must be <= {SPIN_MAX_DUTY:g} x the period ({period_us:g} us), got "
                f"{self.spin_us:g}: a busier SCHED_FIFO loop is throttled by the kernel"
            )


@dataclass(frozen=True)
class RtSettings:
    """Real-time set-up of the control process (applied once before the loop)."""

    #: SCHED_FIFO priority (1..99); 0 = leave the default scheduler.
    priority: int = spec(default=80, ge=0, le=99)
    #: CPU to pin the control process to; None = no pinning.
    cpu: int | None = spec(default=None, ge=0)
    #: mlockall(MCL_CURRENT | MCL_FUTURE) so page faults cannot stall a tick.
    mlock: bool = True
    #: gc.freeze() + gc.disable() before the loop (the loop allocates nothing to collect).
    gc_freeze: bool = True
    #: Hold /dev/cpu_dma_latency at this many us while the loop runs (0 keeps the CPUs out
    #: of deep idle states: measured to halve the median wake-up lateness); None = leave
    #: it. Needs root or the udev rule in systemd/.
    cpu_dma_latency_us: int | None = spec(default=0, ge=0, le=100000)
    #: If true, refusal of FIFO or mlock is fatal instead of a reported degraded mode.
    lock_required: bool = False


@dataclass(frozen=True)
class SafetySettings:
    """Limits the supervisor enforces every tick."""

    #: Soft angle limits, rad, inside the joint's 0..pi/2. References are clamped into
    #: them; STOPPING ramps down to angle_min_rad.
    angle_min_rad: float = spec(default=0.05, ge=0.0, le=math.pi / 2)
    angle_max_rad: float = spec(default=1.45, ge=0.0, le=math.pi / 2)
    #: A measured angle beyond angle_max_rad + margin (any state) or below
    #: angle_min_rad - margin while TRACKING is a FAULT, rad.
    angle_margin_rad: float = spec(default=0.1, ge=0.0, le=1.0)
    #: A measured pressure above this is a FAULT, bar gauge.
    pressure_max_bar: float = spec(default=5.0, gt=0.0, le=8.0)
    #: |r - theta| above this while TRACKING is a FAULT (runaway, lost sensor), rad.
    tracking_error_max_rad: float = spec(default=0.5, gt=0.0, le=3.2)
    #: STOPPING ramps the reference down at this speed, rad/s.
    stop_speed_rad_s: float = spec(default=0.3, gt=0.0, le=10.0)
    #: After the ramp reaches angle_min_rad the valve vents (safe voltage) this long
    #: before the state becomes IDLE, s.
    stop_vent_s: float = spec(default=0.5, ge=0.0, le=60.0)
    #: Command timeout: STOPPING that has not finished after this long goes to IDLE
    #: (safe output) anyway, s.
    stop_timeout_s: float = spec(default=15.0, gt=0.0, le=600.0)

    def __post_init__(self) -> None:
        if not self.angle_min_rad < self.angle_max_rad:
            raise ValueError(
                f"angle_min_rad must be < angle_max_rad, got {self.angle_min_rad} >= "
                f"{self.angle_max_rad}"
            )


@dataclass(frozen=True)
class HalSettings:
    """Which backend the control process drives; only the chosen section is needed."""

    backend: Literal["sim", "daqmx"] = "sim"
    sim: SimSettings | None = None
    daqmx: DaqmxSettings | None = None

    def __post_init__(self) -> None:
        section = getattr(self, self.backend)
        if section is None:
            raise ValueError(
                f"backend is {self.backend!r} but the hal.{self.backend} section is missing"
            )


@dataclass(frozen=True)
class Settings:
    """A whole daemon configuration file."""

    #: Directory with muscle/valve/sensors/mechanism.yaml (relative: to the repo root).
    calibration_dir: str = "calibration"
    loop: LoopSettings = field(default_factory=LoopSettings)
    rt: RtSettings = field(default_factory=RtSettings)
    safety: SafetySettings = field(default_factory=SafetySettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    hal: HalSettings = field(default_factory=lambda: HalSettings(sim=SimSettings()))
    daemon: DaemonSettings = field(default_factory=DaemonSettings)

    def __post_init__(self) -> None:
        # The manager checks trajectories against control.trajectory, the loop against
        # safety: wider trajectory limits would let the manager accept what the loop
        # then refuses (or, worse, disagree about the stop ramp's end).
        tl, sf = self.control.trajectory, self.safety
        for key, got, lo, hi in (("angle_min_rad", tl.angle_min_rad, sf.angle_min_rad, None),
                                 ("angle_max_rad", tl.angle_max_rad, None, sf.angle_max_rad)):
            if (lo is not None and got < lo) or (hi is not None and got > hi):
                raise ValueError(
                    f"control.trajectory.{key} ({got:g} rad) must lie within the soft limits "
                    f"safety.angle_min_rad..angle_max_rad ({sf.angle_min_rad:g}.."
                    f"{sf.angle_max_rad:g} rad)")

    @property
    def period_s(self) -> float:
        """Loop period, s."""
        return 1.0 / self.loop.rate_hz


def _abs(p: str, base: Path) -> str:
    if not p:
        return p
    q = Path(p).expanduser()
    return str(q if q.is_absolute() else (base / q))


def _resolve_paths(obj, names: tuple[str, ...], base: Path):
    """Replace the named str fields of a dataclass with absolute paths (if present)."""
    fields = {f.name for f in dataclasses.fields(obj)}
    changes = {
        n: _abs(getattr(obj, n), base)
        for n in names
        if n in fields and isinstance(getattr(obj, n), str)
    }
    return dataclasses.replace(obj, **changes) if changes else obj


def resolve(settings: Settings, base: Path = REPO_ROOT) -> Settings:
    """``settings`` with every relative path made absolute against ``base``."""
    return dataclasses.replace(
        settings,
        calibration_dir=_abs(settings.calibration_dir, base),
        control=_resolve_paths(settings.control, ("controller", "model_set"), base),
        daemon=_resolve_paths(settings.daemon, ("socket", "state_dir"), base),
    )


def load_settings(path: str | Path) -> Settings:
    """Load a configuration file; relative paths inside it resolve against the repo root.

    Raises :class:`pam_rt.config.ConfigError` naming the file, key and reason.
    """
    return resolve(load(path, Settings))
