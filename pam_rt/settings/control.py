"""Schema of the ``control:`` section of config/sim.yaml and config/rig.yaml.

Every field has a default so an installation file only states what it changes, except
what the loop's safety depends on: ``controller`` (outer ``hinf``) and ``pid`` with all of
its gains (outer ``pid``) must be stated in a file. Units are in the key names: bar gauge,
rad (0 = horizontal, positive up), s, Hz.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pam_rt.config import check_less, spec
from pam_rt.settings.safety import ANGLE_MAX_RAD, ANGLE_MIN_RAD, JOINT_MAX_RAD


@dataclass(frozen=True)
class TrajectoryLimits:
    """What a trajectory may ask of the joint (checked when it is loaded, never in the loop).

    The soft angle limits lie inside the mechanical range 0..pi/2; the velocity and
    acceleration limits bound the cosine transitions' peaks.
    """

    angle_min_rad: float = spec(default=ANGLE_MIN_RAD, ge=0.0, le=JOINT_MAX_RAD)
    angle_max_rad: float = spec(default=ANGLE_MAX_RAD, ge=0.0, le=JOINT_MAX_RAD)
    max_velocity_rad_s: float = spec(default=2.0, gt=0.0, le=20.0)
    max_accel_rad_s2: float = spec(default=10.0, gt=0.0, le=500.0)
    #: Longest trajectory accepted (the telemetry and the run files are sized for it), s.
    max_duration_s: float = spec(default=600.0, gt=0.0, le=86400.0)

    def __post_init__(self) -> None:
        check_less(self, "angle_min_rad", "angle_max_rad")


@dataclass(frozen=True)
class PidGains:
    """Outer PID baseline: pressure demand [bar] from the angle error e = r - theta [rad].

    u = u_ff + kp e + ki int(e) + kd * N s/(s + N) e, back-calculation anti-windup with
    tracking time tt_s against the pressure limits. Tuning: see pam_rt.control.pid.
    Every gain is required in a file: the loop's stability depends on them all.
    """

    kp_bar_per_rad: float = spec(default=2.0, required=True, ge=0.0)
    ki_bar_per_rad_s: float = spec(default=12.0, required=True, ge=0.0)
    kd_bar_s_per_rad: float = spec(default=0.05, required=True, ge=0.0)
    #: Derivative filter cut-off N, rad/s.
    derivative_filter_rad_s: float = spec(default=60.0, required=True, gt=0.0)
    #: Anti-windup tracking time constant, s.
    tt_s: float = spec(default=0.1, required=True, gt=0.0)


@dataclass(frozen=True)
class ControlSettings:
    """The run-time controller: which outer law and feedforward, the files they read,
    the pressure-demand limits and the inner loop's and velocity estimator's constants."""

    #: Controller YAML (relative paths resolve against the configuration file's folder).
    #: Required in a file with outer "hinf": the controller must be chosen for the rig and
    #: its rate.
    controller: str = spec(default="controllers/paper_M8_1000hz.yaml",
                           required_when=("outer", "hinf"))
    #: Model set used by the scheduled feedforward.
    model_set: str = "calibration/model_set.yaml"
    outer: Literal["hinf", "pid"] = "hinf"
    feedforward: Literal["none", "nominal", "scheduled"] = "none"
    #: With feedforward "scheduled": also cancel the muscle's hysteresis force (the
    #: Dahl element of calibration/muscle.yaml) along the reference.
    feedforward_hysteresis: bool = False
    #: The fraction of the modelled hysteresis force the compensation cancels (0..1.5),
    #: dimensionless: the element's size and the force map's slope both vary from
    #: muscle to muscle, and over-cancelling drops the arm at a descent's start.
    feedforward_hysteresis_gain: float = spec(default=1.0, ge=0.0, le=1.5)
    #: Pressure demand limits of the outer loop (anti-windup acts against these), bar gauge.
    pressure_min_bar: float = spec(default=0.0, ge=0.0)
    pressure_max_bar: float = spec(default=4.0, gt=0.0, le=6.0)
    #: Bound the demand below by the muscle's slack pressure at the measured angle (less
    #: slack_margin_bar): below it the muscle gives no more downward torque, and an outer
    #: loop that does not know it winds up (pam_rt.control.limits).
    slack_limit: bool = True
    #: How far below the slack pressure the demand may go, bar.
    slack_margin_bar: float = spec(default=0.05, ge=0.0, le=1.0)
    #: The demand stays this far below the valve's supply pressure, bar.
    supply_margin_bar: float = spec(default=0.1, ge=0.0, le=2.0)
    #: Anti-windup of the H-infinity loop's Ks states: the fraction (0..1) of Hanus'
    #: back-calculation of the realised demand into Ks' input (0: W1 only; 1: the whole
    #: controller, undamped for a Ks zero at z = 1), dimensionless.
    ks_conditioning: float = spec(default=0.7, ge=0.0, le=1.0)
    #: Inner feedback-linearisation loop gain Kp of eq. 12, 1/s (pressure error time
    #: constant 1/Kp).
    pressure_gain_per_s: float = spec(default=40.0, gt=0.0, le=1000.0)
    #: Integral action of the inner loop, 1/Ti in r = p_d' + Kp (e + Ki int e dt), 1/s
    #: (0: proportional only). It takes out flows the valve model does not see (null
    #: offset, leakage); Ki = Kp / 4 is critically damped.
    pressure_integral_per_s: float = spec(default=80.0, ge=0.0, le=1000.0)
    #: The inner loop's flow inversion uses at least the orifice flux at this pressure
    #: difference (near atmosphere the vent flux vanishes), bar.
    flux_floor_bar: float = spec(default=0.02, ge=0.0, le=1.0)
    #: Active damping of the arm: the pressure demand falls by this much per rad/s of
    #: velocity error (omega_est - r'), bar s/rad (0: off). The muscle's friction slides
    #: at large motions, and the arm's mode (about 4 Hz) then has little damping of its
    #: own, above what the outer loop's bandwidth can reach.
    damping_bar_s_per_rad: float = spec(default=0.0, ge=0.0, le=1.0)
    #: Below this measured pressure the active damping fades linearly to 0 at atmosphere,
    #: bar: there the vent's flow vanishes, the pressure cannot follow the damping term,
    #: and it only adds lag (a limit cycle at 0.1 rad with a strong muscle). H-infinity
    #: outer loop only: the PID's derivative gain is its own velocity term.
    damping_fade_bar: float = spec(default=0.2, gt=0.0, le=5.0)
    #: After a host stall (a tick interval beyond 1.5 periods), for this long the inner
    #: loop's proportional gain is at most 1/stall: the next command may be held
    #: through another stall, and a correction then does not overshoot, s (0: off).
    stall_guard_s: float = spec(default=0.0, ge=0.0, le=1.0)
    #: Cut-off of the angle-velocity estimator (2nd-order state-variable filter), Hz.
    velocity_cutoff_hz: float = spec(default=20.0, gt=0.0, le=500.0)
    #: Damping ratio of the velocity estimator.
    velocity_damping: float = spec(default=0.8, gt=0.0, le=5.0)
    #: Outer PID gains; required in a file with outer "pid" (no default tuning).
    pid: PidGains = spec(default_factory=PidGains, required_when=("outer", "pid"))
    trajectory: TrajectoryLimits = field(default_factory=TrajectoryLimits)

    def __post_init__(self) -> None:
        check_less(self, "pressure_min_bar", "pressure_max_bar")
