"""The ``safety:`` section: the limits the supervisor enforces every tick.

Angles in rad (0 = horizontal, positive up), pressures in bar gauge, times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pam_rt.config import check_less, spec

#: Top of the joint's mechanical range (vertical; 0 = horizontal), rad.
JOINT_MAX_RAD = math.pi / 2
#: Default soft angle limits inside the mechanical range, rad.
ANGLE_MIN_RAD = 0.05
ANGLE_MAX_RAD = 1.45


@dataclass(frozen=True)
class SafetySettings:
    """Limits the supervisor enforces every tick.

    Every key is required in a file (``spec(required=True)``): a configuration that left
    one out would otherwise run on a limit nobody chose for that rig. The defaults serve
    code that builds the dataclass itself (tests).
    """

    #: Soft angle limits, rad, inside the joint's 0..pi/2. References are clamped into
    #: them; STOPPING ramps down to angle_min_rad.
    angle_min_rad: float = spec(default=ANGLE_MIN_RAD, required=True, ge=0.0, le=JOINT_MAX_RAD)
    angle_max_rad: float = spec(default=ANGLE_MAX_RAD, required=True, ge=0.0, le=JOINT_MAX_RAD)
    #: A measured angle beyond angle_max_rad + margin (any state) or below
    #: angle_min_rad - margin while TRACKING is a FAULT, rad.
    angle_margin_rad: float = spec(default=0.1, required=True, ge=0.0, le=1.0)
    #: A measured pressure above this is a FAULT, bar gauge.
    pressure_max_bar: float = spec(default=5.0, required=True, gt=0.0, le=8.0)
    #: |r - theta| above this while TRACKING is a FAULT (runaway, lost sensor), rad.
    tracking_error_max_rad: float = spec(default=0.5, required=True, gt=0.0, le=3.2)
    #: STOPPING ramps the reference down at this speed, rad/s.
    stop_speed_rad_s: float = spec(default=0.3, required=True, gt=0.0, le=10.0)
    #: After the ramp reaches angle_min_rad the valve vents (safe voltage) this long
    #: before the state becomes IDLE, s.
    stop_vent_s: float = spec(default=0.5, required=True, ge=0.0, le=60.0)
    #: Command timeout: STOPPING that has not finished after this long goes to IDLE
    #: (safe output) anyway, s.
    stop_timeout_s: float = spec(default=15.0, required=True, gt=0.0, le=600.0)
    #: Actuation supervision (closed-loop states, pam_rt.runtime.plant_watch): a valve
    #: command at least this far from the valve's centre towards fill or vent has left
    #: the dead band: "the valve is driven", V.
    actuation_deflection_V: float = spec(default=0.3, gt=0.0, le=10.0)
    #: ... from then on the pressure must move this far in the commanded direction ...
    actuation_response_bar: float = spec(default=0.1, gt=0.0, le=8.0)
    #: ... every this long (counted from when the command left the dead band) ...
    actuation_time_s: float = spec(default=0.2, gt=0.0, le=5.0)
    #: ... else, once the pressure error on that side (p_d - p filling, p - p_d venting)
    #: exceeds this, FAULT ACTUATION, bar. The twin's healthy runs stay under a third.
    actuation_error_bar: float = spec(default=0.1, gt=0.0, le=8.0)
    #: Both raw input channels repeating their value exactly for longer than this is a
    #: FAULT STALE_INPUT (a frozen acquisition), s. A real 16-bit ADC reading the
    #: transducers' noise never repeats that long; raise it for a quiet, coarse ADC.
    stale_input_s: float = spec(default=0.02, gt=0.0, le=10.0)
    #: RESET with the joint above angle_max_rad + angle_margin_rad (on the upper stop):
    #: vent at the safe voltage until it is back inside angle_max_rad, for at most
    #: this long before ANGLE_LIMIT latches again, s.
    recovery_timeout_s: float = spec(default=20.0, gt=0.0, le=600.0)

    def __post_init__(self) -> None:
        check_less(self, "angle_min_rad", "angle_max_rad")
