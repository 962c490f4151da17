"""Pressure feedforward of the 2-DOF outer loop: ``none | nominal | scheduled``.

All three give p_ff [bar gauge] and its time derivative p_ff' [bar/s] (for the inner
loop's p_d') from the reference r [rad], r' [rad/s], r'' [rad/s^2]:

* ``none``:      p_ff = 0;
* ``nominal``:   the nominal model's inverse, p_ff = j r'' + c r' + k r (the midrange
  model the controller was designed for, docs/lsdp.md). The local models have no
  offset, so k r is not the holding pressure on this rig: it is here for comparison,
  use ``scheduled``;
* ``scheduled``: the identified static pressure-angle map at r plus the local model's
  dynamics at the reference angle,

      p_ff = p_static(r) + j(r) r'' + c(r) r'

  where j(r), c(r) interpolate the model set linearly between the centres of the local
  models' angle ranges (held constant beyond the first / last centre) and p_static is a
  monotone cubic (PCHIP) through the static map (held beyond its ends). The model set's
  spread in k is mostly this known dependence on angle, so the static map takes it out
  of the feedback loop's hands.

Optionally (``control.feedforward_hysteresis``, with ``scheduled``) the muscle's
hysteresis is compensated along the reference: the Dahl element of calibration/
muscle.yaml (the twin's function, driven by the reference's muscle-length rate
L_r' = -r(theta_r) r') gives the force F_h the muscle adds, and

    p_ff += -g F_h / (dF/dp at kappa(r))

with g = ``control.feedforward_hysteresis_gain`` (0..1.5): the fraction of the modelled
force cancelled. The element is driven by the reference, not by the arm, so a full
cancellation drops the pressure by 2 h / (dF/dp) at a descent's start whether or not
the arm follows, and a muscle stronger than its map then falls ahead of the reference;
half of it takes most of the break-away lag out (docs/lsdp.md, "Hysteresis").

The identified static map is taken at rest (F_h = 0); on a descent the element adds
tension and on a climb it removes it, which the slow outer loop otherwise has to
integrate away.

p_ff' leaves out the terms in r''' (the cosine transitions' r'' steps at the joints, so
r''' is impulsive there): nominal p_ff' = c r'' + k r', scheduled
p_ff' = p_static'(r) r' + c(r) r''.
"""

from __future__ import annotations

import bisect

import numpy as np
from scipy.interpolate import PchipInterpolator

from pam_rt.control.errors import ControllerError
from pam_rt.files.model_set import ModelSet, nominal_of
from pam_rt.model.mechanism import contraction_m, moment_arm_m
from pam_rt.model.muscle import dahl_sigma_h, force_coeffs, hysteresis_rate_N_s
from pam_rt.model.params import PlantParams

__all__ = [
    "Feedforward",
    "NoFeedforward",
    "NominalFeedforward",
    "ScheduledFeedforward",
    "HysteresisCompensation",
    "make_feedforward",
]


class Feedforward:
    """Base: ``eval(r, rd, rdd) -> p_ff``; ``u_ff`` and ``u_ff_dot`` hold the last values."""

    mode = "none"

    def __init__(self) -> None:
        self.u_ff = 0.0
        self.u_ff_dot = 0.0

    def eval(self, r: float, rd: float, rdd: float, dt: float) -> float:
        """p_ff [bar] at reference (r, r', r''); a stateful part (the hysteresis
        compensation) advances by ``dt`` [s] (0: evaluate without advancing)."""
        self.u_ff = 0.0
        self.u_ff_dot = 0.0
        return 0.0

    def reset(self) -> None:
        """Forget internal state (bumpless start); stateless modes do nothing."""


class NoFeedforward(Feedforward):
    pass


class NominalFeedforward(Feedforward):
    mode = "nominal"

    def __init__(self, j: float, c: float, k: float):
        super().__init__()
        self.j, self.c, self.k = float(j), float(c), float(k)

    def eval(self, r: float, rd: float, rdd: float, dt: float) -> float:
        u = self.j * rdd + self.c * rd + self.k * r
        self.u_ff = u
        self.u_ff_dot = self.c * rdd + self.k * rd
        return u


#: Angle range [rad] and points of the compensation's tables (1 mrad spacing).
_TABLE_RANGE_RAD = (-0.1, 1.7)
_TABLE_POINTS = 1801


class HysteresisCompensation:
    """Dahl hysteresis force along the reference and the pressure that cancels it.

    ``step(r, rd, p_bar, dt) -> (dp [bar], dp/dt [bar/s])``; state F_h [N], forward
    Euler over ``period_s`` (sigma |L'| T / h is about 0.01 at 1 kHz: well inside
    stability). Over dt != T (skipped slots) with the inputs held, the Dahl element is
    linear in F_h, F_h' = lam (F_inf - F_h) with lam = sigma |L'| / h, and the Euler
    steps compose in closed form: F_h <- F_inf + (F_h - F_inf) (1 - lam T)^(dt / T),
    which for dt = n T is n Euler steps exactly; dt = 0 evaluates without advancing.
    """

    def __init__(self, plant: PlantParams, period_s: float, gain: float = 1.0):
        if not 0.0 <= gain <= 1.5:
            raise ValueError(f"hysteresis compensation gain must lie in [0, 1.5], got {gain}")
        mech = plant.mechanism
        mus = plant.muscle
        self.hy = mus.hysteresis
        self.T = float(period_s)
        self.f_h = 0.0
        self.gain = float(gain)
        # contraction [%], moment arm [m] and dF/dp [N/bar] of the reference angle,
        # tabulated once: the slider-crank and the force map cost more per tick than the
        # rest of the law (1 mrad spacing; all three are smooth in theta)
        lo, hi = _TABLE_RANGE_RAD
        n = _TABLE_POINTS
        dth = (hi - lo) / (n - 1)
        kap = 100.0 / mus.nominal_length_m
        self._th0 = lo
        self._inv_h = 1.0 / dth
        self._xmax = float(n - 1)
        self._kappa = [contraction_m(lo + i * dth, mech) * kap for i in range(n)]
        self._arm = [moment_arm_m(lo + i * dth, mech) for i in range(n)]
        self._dfdp = [force_coeffs(k, mus.force_map)[1] for k in self._kappa]

    def reset(self) -> None:
        self.f_h = 0.0

    def _at(self, r: float) -> tuple[float, float, float]:
        """(contraction %, moment arm m, dF/dp N/bar) at angle ``r`` [rad], interpolated
        (held beyond the table)."""
        x = (r - self._th0) * self._inv_h
        if not x > 0.0:  # also NaN: the table's first entry
            return self._kappa[0], self._arm[0], self._dfdp[0]
        if x >= self._xmax:
            return self._kappa[-1], self._arm[-1], self._dfdp[-1]
        i = int(x)
        w = x - i
        k, a, f = self._kappa, self._arm, self._dfdp
        return (k[i] + w * (k[i + 1] - k[i]), a[i] + w * (a[i + 1] - a[i]),
                f[i] + w * (f[i + 1] - f[i]))

    def step(self, r: float, rd: float, p_bar: float, dt: float) -> tuple[float, float]:
        kappa, arm, dfdp = self._at(r)
        ldot = -arm * rd
        sig, h = dahl_sigma_h(self.hy, kappa, p_bar)  # the twin's element; h includes p
        rate = hysteresis_rate_N_s(self.f_h, ldot, p_bar, sig, h, 0.0)
        if dt == self.T:
            self.f_h += self.T * rate
        elif dt > 0.0 and ldot != 0.0:
            f_inf = h if ldot > 0.0 else -h
            q = 1.0 - sig * abs(ldot) * self.T / h  # one Euler step's contraction
            self.f_h = f_inf + (self.f_h - f_inf) * (q ** (dt / self.T) if q > 0.0 else 0.0)
            rate = hysteresis_rate_N_s(self.f_h, ldot, p_bar, sig, h, 0.0)
        if dfdp <= 0.0:
            return 0.0, 0.0
        return -self.gain * self.f_h / dfdp, -self.gain * rate / dfdp


class ScheduledFeedforward(Feedforward):
    mode = "scheduled"

    def __init__(
        self,
        model_set: ModelSet,
        source: str = "<model set>",
        hysteresis: HysteresisCompensation | None = None,
    ):
        super().__init__()
        self.hysteresis = hysteresis
        sm = model_set.static_map
        if sm is None:
            raise ControllerError(
                source,
                "static_map",
                "feedforward 'scheduled' needs the model set's static pressure-angle map, "
                "and this model set has none (identify one, or use 'nominal' / 'none')",
            )
        th = np.asarray(sm.theta, dtype=np.float64)
        pb = np.asarray(sm.p_bar, dtype=np.float64)
        pc = PchipInterpolator(th, pb)
        coef = pc.c  # (4, n-1): p = c0 dx^3 + c1 dx^2 + c2 dx + c3 in each interval
        self._sx = [float(v) for v in th]
        self._c0 = [float(v) for v in coef[0]]
        self._c1 = [float(v) for v in coef[1]]
        self._c2 = [float(v) for v in coef[2]]
        self._c3 = [float(v) for v in coef[3]]
        ms = sorted(model_set.models, key=lambda m: 0.5 * (m.theta[0] + m.theta[1]))
        self._mx = [0.5 * (m.theta[0] + m.theta[1]) for m in ms]
        self._mj = [float(m.j) for m in ms]
        self._mc = [float(m.c) for m in ms]
        for a, b in zip(self._mx, self._mx[1:], strict=False):
            if not b > a:
                raise ControllerError(
                    source, "models", "two local models share the same angle-range centre"
                )

    def static(self, r: float) -> tuple[float, float]:
        """(p_static(r) [bar], dp_static/dr [bar/rad]); held constant beyond the map."""
        x = self._sx
        if r <= x[0]:
            return self._c3[0], 0.0
        n = len(x)
        if r >= x[n - 1]:
            i = n - 2
            d = x[n - 1] - x[i]
            return (((self._c0[i] * d + self._c1[i]) * d + self._c2[i]) * d + self._c3[i]), 0.0
        i = bisect.bisect_right(x, r) - 1
        d = r - x[i]
        c0, c1, c2 = self._c0[i], self._c1[i], self._c2[i]
        p = ((c0 * d + c1) * d + c2) * d + self._c3[i]
        dp = (3.0 * c0 * d + 2.0 * c1) * d + c2
        return p, dp

    def local(self, r: float) -> tuple[float, float]:
        """(j(r), c(r)) interpolated between the local models' range centres."""
        x = self._mx
        n = len(x)
        if r <= x[0]:
            return self._mj[0], self._mc[0]
        if r >= x[n - 1]:
            return self._mj[n - 1], self._mc[n - 1]
        i = bisect.bisect_right(x, r) - 1
        w = (r - x[i]) / (x[i + 1] - x[i])
        return (
            self._mj[i] + w * (self._mj[i + 1] - self._mj[i]),
            self._mc[i] + w * (self._mc[i + 1] - self._mc[i]),
        )

    def eval(self, r: float, rd: float, rdd: float, dt: float) -> float:
        ps, dps = self.static(r)
        j, c = self.local(r)
        u = ps + j * rdd + c * rd
        du = dps * rd + c * rdd
        if self.hysteresis is not None:
            dp, ddp = self.hysteresis.step(r, rd, u, dt)
            u += dp
            du += ddp
        self.u_ff = u
        self.u_ff_dot = du
        return u

    def reset(self) -> None:
        if self.hysteresis is not None:
            self.hysteresis.reset()


def make_feedforward(
    mode: str,
    *,
    nominal: tuple[float, float, float] | None = None,
    model_set: ModelSet | None = None,
    source: str = "<model set>",
    hysteresis: HysteresisCompensation | None = None,
) -> Feedforward:
    """Build the feedforward ``mode``; ControllerError if its data is missing.

    ``hysteresis`` (scheduled only) adds the muscle-hysteresis compensation.
    """
    if hysteresis is not None and mode != "scheduled":
        raise ControllerError(
            source, "", f"hysteresis compensation needs feedforward 'scheduled', not {mode!r}"
        )
    if mode == "none":
        return NoFeedforward()
    if mode == "nominal":
        if nominal is None:
            if model_set is None:
                raise ControllerError(source, "", "feedforward 'nominal' needs a nominal model")
            # the nominal the design used: the set's stated one, else its midrange
            nm = nominal_of(model_set)
            nominal = (nm.j, nm.c, nm.k)
        return NominalFeedforward(*nominal)
    if mode == "scheduled":
        if model_set is None:
            raise ControllerError(source, "", "feedforward 'scheduled' needs a model set")
        return ScheduledFeedforward(model_set, source, hysteresis)
    raise ControllerError(source, "feedforward", f"unknown feedforward mode {mode!r}")
