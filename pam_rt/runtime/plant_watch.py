"""Watches on the plant and the input link: does the plant answer the valve, do the
inputs still move?

Pure logic, allocation-free per tick (floats in, an int code out); the
:class:`~pam_rt.runtime.supervisor.Supervisor` owns one of each and formats the fault's
reason once, when it latches.

**Actuation** (:class:`ActuationWatch`). An *episode* runs from the tick the valve
command leaves the dead band, ``actuation_deflection_V`` from the valve's centre on one
side (fill or vent), while it stays out on that side and the pressure error on that
side, ``p_d - p`` filling or ``p - p_d`` venting, is positive (there is something for
the pressure to answer). Within an episode the pressure must move by
``actuation_response_bar`` in the commanded direction every ``actuation_time_s`` (each
time it does, the window restarts from there). When it has not, and the error on that
side now exceeds ``actuation_error_bar``, the plant is not answering the valve. The
window counts from when the command left the dead band, not from when the error grew:
a stuck valve is caught while the demand is still moving away from it (within 1 s of a
hold change), where a working valve answers a command past the dead band within tens of
ms. The likely cause, from what the pressure did meanwhile:

- filling and the pressure *fell*: the supply is gone (the open fill path vents the
  muscle into the empty supply line) -> :data:`CAUSE_SUPPLY_LOSS`;
- filling and the pressure stayed: a stuck valve or a leak -> :data:`CAUSE_NO_FILL`;
- venting and the pressure did not fall: a stuck valve -> :data:`CAUSE_NO_VENT`.

On the twin's healthy runs (the paper trajectory, fast strokes, the +-20 % corners, at
1 kHz and 250 Hz) the pressure error stays under a third of ``actuation_error_bar``
whenever the command is out of the dead band: the inner loop's feedback keeps it small
while the valve answers.

**Stale inputs** (:class:`StaleWatch`). Both raw channels repeating their previous
value exactly, for longer than ``stale_input_s`` and over at least
:data:`STALE_MIN_REPEATS` reads: a frozen acquisition (a 16-bit ADC reading transducer
noise of millivolts never repeats on both channels that long). The reads count because
loop time jumps over a stall: the tick after a long one runs at once, a few us after it
in wall time but a stall later in loop time, and may read the same sample again.

Pressures bar gauge, volts V, times s.
"""

from __future__ import annotations

__all__ = [
    "ActuationWatch",
    "StaleWatch",
    "CAUSE_NONE",
    "CAUSE_SUPPLY_LOSS",
    "CAUSE_NO_FILL",
    "CAUSE_NO_VENT",
    "CAUSE_TEXT",
]

CAUSE_NONE = 0
CAUSE_SUPPLY_LOSS = 1
CAUSE_NO_FILL = 2
CAUSE_NO_VENT = 3

#: The likely cause each code names (the supervisor adds the numbers).
CAUSE_TEXT = {
    CAUSE_SUPPLY_LOSS: "likely supply loss (pressure falling while the valve fills)",
    CAUSE_NO_FILL: "likely a stuck valve or a leak (pressure not rising while the valve fills)",
    CAUSE_NO_VENT: "likely a stuck valve (pressure not falling while the valve vents)",
}

_NAN = float("nan")


class ActuationWatch:
    """Is the plant answering the valve? (see the module docstring).

    ``centre_V`` the valve's centre voltage, ``fill_above`` whether volts above it fill.
    After a non-zero :meth:`update`: ``p_start`` / ``t_start`` where the failed
    episode began, ``u`` / ``p_d`` / ``p`` the last values seen.
    """

    def __init__(
        self,
        centre_V: float,
        fill_above: bool,
        deflection_V: float,
        error_bar: float,
        response_bar: float,
        time_s: float,
    ):
        self.centre = float(centre_V)
        self.sign = 1.0 if fill_above else -1.0
        self.deflection = float(deflection_V)
        self.error = float(error_bar)
        self.response = float(response_bar)
        self.time_s = float(time_s)
        self.u = self.p_d = self.p = _NAN
        self.reset()

    def reset(self) -> None:
        """Forget the present episode (a state change, a bumpless restart)."""
        self.side = 0  # +1 filling, -1 venting, 0 no episode
        self.t_start = _NAN
        self.p_start = _NAN  # pressure where the episode (re)started
        self.p_first = _NAN  # pressure where the episode first started (cause)

    def update(self, t: float, u: float, p_d: float, p: float) -> int:
        """One closed-loop tick: command ``u`` [V], demand ``p_d`` and measured ``p``
        [bar]. Returns a CAUSE_* code (0 while the plant answers)."""
        x = (u - self.centre) * self.sign  # > 0 fills
        if x >= self.deflection:
            side = 1
            e = p_d - p
        elif x <= -self.deflection:
            side = -1
            e = p - p_d
        else:
            side = 0
            e = 0.0
        if not e > 0.0:  # in the dead band, nothing to answer (or NaN)
            if self.side:
                self.reset()
            return CAUSE_NONE
        if side != self.side:
            self.side = side
            self.t_start = t
            self.p_start = self.p_first = p
            return CAUSE_NONE
        if (p - self.p_start) * side >= self.response:  # it answers: watch from here
            self.t_start = t
            self.p_start = p
            return CAUSE_NONE
        if t - self.t_start < self.time_s or e <= self.error:
            return CAUSE_NONE
        self.u, self.p_d, self.p = u, p_d, p
        if side < 0:
            return CAUSE_NO_VENT
        if self.p_first - p >= self.response:
            return CAUSE_SUPPLY_LOSS
        return CAUSE_NO_FILL


#: Reads that must repeat the same sample, besides the time, before inputs are stale:
#: the tick after a stall may read the sample of the stalled tick once more (measured: a
#: realtime demo under two CPU hogs latched STALE_INPUT on one repeat across a 35 ms
#: tick); at rest both channels repeat between two reads about once in 2000 reads, three
#: times in a row practically never. A frozen acquisition repeats at every tick.
STALE_MIN_REPEATS = 3


class StaleWatch:
    """Both raw input channels unchanged for longer than ``stale_s`` and over at least
    :data:`STALE_MIN_REPEATS` repeated reads (see the module docstring). After a True
    :meth:`update`: ``since`` when the repeat began, ``v_p`` and ``v_a`` the repeated
    volts."""

    def __init__(self, stale_s: float):
        self.stale_s = float(stale_s)
        self.reset()

    def reset(self) -> None:
        self.v_p = _NAN
        self.v_a = _NAN
        self.since = _NAN
        self.repeats = 0

    def update(self, t: float, v_p: float, v_a: float) -> bool:
        if v_p == self.v_p and v_a == self.v_a:
            self.repeats += 1
            return self.repeats >= STALE_MIN_REPEATS and t - self.since > self.stale_s
        self.v_p = v_p
        self.v_a = v_a
        self.since = t
        self.repeats = 0
        return False
