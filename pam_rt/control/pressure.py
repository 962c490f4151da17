"""Inner pressure loop: feedback linearisation of the muscle chamber (paper eq. 11-13).

Units: pressures in bar gauge at the interface, Pa absolute inside; angles rad; volts.

The law, one tick:

1. external input (eq. 12) with integral action: ``r = p_d' + Kp (e + Ki z)`` [bar/s],
   e = p_d - p, z = integral of e dt, the pressure rate the chamber should have. The
   inversion below is exact only for the valve and chamber the model describes; a real
   valve's null offset or a worn spool's leakage is a flow the model does not see, which
   a proportional law can only answer with a steady pressure error (mdot_err / (Kp V /
   kappa R T)). The integral (``ki_per_s`` = 1/Ti, 0 = off) takes it out; it integrates
   over the tick's dt (at most one period: over a stall the valve was held, and that
   error is not the valve's), stops while the spool sits at an end and the error pushes it
   further (conditional integration), and its contribution stays within
   +-``INTEGRAL_LIMIT_BAR_S``;
2. required net mass flow from the chamber dynamics (eq. 3, p absolute):

       p' = kappa / V(s) (R T mdot - p dV/ds s')
       =>  mdot = (V r / kappa + p dV/ds s') / (R T)

   with s = contraction(theta), s' = moment_arm(theta) * omega (the velocity estimate),
   V including the dead volume: the twin's own physics functions, fed with the
   calibration/ parameters (the model, which a perturbed twin does not follow exactly),
   tabulated over theta at construction (V(theta), dV/dtheta) for speed;
3. the spool position delivering it. The net flow through the 5/3 valve at spool
   position xi is

       q(xi) = a_fill(xi) Phi(p_s -> p) - a_vent(xi) Phi(p -> p_atm),
       Phi(up -> down) = p_up psi(p_down / p_up) / sqrt(R T)    [kg/(s m^2)]

   (Saint-Venant with its choked branch, eq. 4-5), with the valve's effective-area
   characteristic including the mid-position underlap leakage. For the present p,
   q(xi) is monotone in xi (a_fill rises, a_vent falls), so it is inverted by bisection
   on a table of (a_fill, a_vent) precomputed over a fine xi grid and linear
   interpolation in the bracketing cell: no allocation per tick, and the leakage around
   the centre is compensated automatically (holding a pressure needs a slightly negative
   xi that balances supply leakage against exhaust leakage);
4. volts = centre +- half_span * xi (``fill_side``), clamped to the command range.

A demand the valve cannot deliver saturates the spool at +-1 (full open); ``saturated``
says so. Within ``flux_floor_bar`` of atmosphere (venting) or of the supply (filling)
the orifice's flux is taken as its value at that difference, so that an empty muscle
does not make the valve chatter between full vent and fill on sensor noise.
"""

from __future__ import annotations

import math

from pam_rt.model.mechanism import contraction_m, moment_arm_m
from pam_rt.model.muscle import dvolume_ds_m2, volume_m3
from pam_rt.model.params import PlantParams
from pam_rt.model.valve import mass_flow_kg_s, orifice_areas_m2

__all__ = [
    "PressureController",
    "PA_PER_BAR",
    "XI_TABLE_POINTS",
    "THETA_TABLE_POINTS",
    "THETA_TABLE_RANGE_RAD",
]

PA_PER_BAR = 1e5
#: Points of the spool-position grid the flow-map table is built from (odd: xi = 0 is one).
XI_TABLE_POINTS = 801
#: Grid points whose areas a straight line through their neighbours reproduces within
#: this fraction of the full area are dropped from the table.
XI_TABLE_TOL = 1e-12
#: Largest rate the integral action may add to the requested dp/dt, bar/s (about what a
#: 0.3 V null offset asks at mid pressure: beyond, the valve is broken, not offset).
INTEGRAL_LIMIT_BAR_S = 20.0
#: Default flux floor of the inversion, bar of pressure difference (see __init__).
FLUX_FLOOR_BAR = 0.02
#: Joint-angle table of the chamber volume and its angle derivative: range [rad] and
#: points (0.5 mrad spacing: interpolation error far below the model's own).
THETA_TABLE_RANGE_RAD = (-0.1, 1.7)
THETA_TABLE_POINTS = 3601


class PressureController:
    """Feedback-linearising pressure controller: ``step(p_d, p_d_dot, p, theta, omega) -> V``.

    ``kp_per_s`` is eq. 12's Kp [1/s], ``ki_per_s`` the integral action's 1/Ti [1/s]
    (0: proportional only, the paper's law); one step integrates at most
    ``integral_step_s`` [s] of the error. After a step: ``r_bar_s`` (requested dp/dt),
    ``z_bar_s`` (the integral of the pressure error, bar s),
    ``mdot_kg_s`` (requested net mass flow), ``xi`` (spool position), ``u_volts``,
    ``saturated`` (spool at +-1).
    """

    def __init__(
        self, plant: PlantParams, kp_per_s: float, flux_floor_bar: float = FLUX_FLOOR_BAR,
        ki_per_s: float = 0.0, integral_step_s: float = math.inf, stall_guard_s: float = 0.0,
    ):
        if not kp_per_s > 0.0:
            raise ValueError(f"pressure loop gain must be > 0, got {kp_per_s}")
        if not ki_per_s >= 0.0:
            raise ValueError(f"pressure integral gain must be >= 0, got {ki_per_s}")
        if not flux_floor_bar >= 0.0:
            raise ValueError(f"flux floor must be >= 0 bar, got {flux_floor_bar}")
        self.plant = plant
        self.kp = float(kp_per_s)
        self.ki = float(ki_per_s)
        self._kpki = self.kp * self.ki
        self._zmax = INTEGRAL_LIMIT_BAR_S / self._kpki if self._kpki > 0.0 else 0.0
        self.z_bar_s = 0.0
        # The longest interval one step integrates (the cascade: its period). Over a
        # stall the valve was held, and the pressure error then is the stall's doing,
        # not a flow the model misses: integrating all of it winds the integral up.
        self.T_max = float(integral_step_s)
        # After a host stall the next command may be held through another one (stalls
        # come in clusters): for stall_guard_s after a gap the proportional gain is at
        # most 1/gap, so that a correction held as long as the last gap does not
        # overshoot. A gap is an interval beyond 1.5 periods (needs the period).
        if not stall_guard_s >= 0.0:
            raise ValueError(f"stall guard must be >= 0 s, got {stall_guard_s}")
        self.stall_guard_s = float(stall_guard_s)
        self._gap_dt = 1.5 * self.T_max
        self._guard_left_s = 0.0
        self._kp_guard = self.kp
        v = plant.valve
        g = v.gas
        self._gas = g
        self._bcrit = v.flow.b_critical
        self._kappa = g.kappa
        self._rt = g.R_J_per_kgK * g.T_K
        self._patm = g.atmosphere_bar * PA_PER_BAR
        self._ps = v.supply_bar * PA_PER_BAR + self._patm
        # the flow function's constants (flux_coefficients inlines twin.valve's formula)
        self._inv_kappa = 1.0 / g.kappa
        self._psi_k = 2.0 * g.kappa / (g.kappa - 1.0)
        self._inv_sqrt_rt = 1.0 / math.sqrt(self._rt)
        # Near atmosphere (venting) or near supply (filling) an orifice's flux goes to 0
        # and inverting it would slam the spool to its end for the smallest request; the
        # inversion uses at least the flux at flux_floor_bar of pressure difference. The
        # real flow is then smaller than asked for, which the Kp term absorbs.
        fl = flux_floor_bar * PA_PER_BAR
        self._cv_min = mass_flow_kg_s(1.0, self._patm + fl, self._patm, g, self._bcrit)
        self._cf_min = mass_flow_kg_s(1.0, self._ps, max(self._ps - fl, 0.0), g, self._bcrit)
        cmd = v.command
        self._centre = cmd.centre_V
        self._span = cmd.half_span_V if cmd.fill_side == "above" else -cmd.half_span_V
        self._vmin = cmd.min_V
        self._vmax = cmd.max_V
        # V(theta) and dV/dtheta = dV/ds * ds/dtheta tabulated with the twin's own
        # functions: one linear interpolation per tick instead of five calls with trig.
        nt = THETA_TABLE_POINTS
        self._th0 = THETA_TABLE_RANGE_RAD[0]
        h = (THETA_TABLE_RANGE_RAD[1] - THETA_TABLE_RANGE_RAD[0]) / (nt - 1)
        self._inv_h = 1.0 / h
        self._nt = nt
        self._xmax = float(nt - 1)
        chamber = [self.chamber_exact(self._th0 + i * h) for i in range(nt)]
        self._vol = [c[0] for c in chamber]
        self._dvdth = [c[1] for c in chamber]
        n = XI_TABLE_POINTS
        xs = [-1.0 + 2.0 * i / (n - 1) for i in range(n)]
        areas = [orifice_areas_m2(x, v.flow) for x in xs]
        # Keep only the corners of the area characteristic: where it is piecewise linear
        # (the MPYE's underlap model) the interpolation stays exact and the bisection
        # per tick shrinks to a few steps; curved stretches keep every grid point.
        tol = XI_TABLE_TOL * v.flow.a_eff_max_mm2 * 1e-6
        keep = [0]
        for i in range(1, n - 1):
            j = keep[-1]
            w = (xs[i] - xs[j]) / (xs[i + 1] - xs[j])
            for c in (0, 1):
                lin = areas[j][c] + w * (areas[i + 1][c] - areas[j][c])
                if abs(lin - areas[i][c]) > tol:
                    keep.append(i)
                    break
        keep.append(n - 1)
        self._xi = [xs[i] for i in keep]
        self._af = [areas[i][0] for i in keep]
        self._av = [areas[i][1] for i in keep]
        self._n = len(keep)
        self.r_bar_s = 0.0
        self.mdot_kg_s = 0.0
        self.xi = 0.0
        self.u_volts = self.volts_for_xi(0.0)
        self.saturated = False

    # ----------------------------------------------------------------- pieces
    def volts_for_xi(self, xi: float) -> float:
        """Valve voltage for spool position xi, clamped to the command range."""
        u = self._centre + self._span * xi
        return self._vmin if u < self._vmin else (self._vmax if u > self._vmax else u)

    def required_mass_flow(
        self, rate_bar_s: float, p_bar: float, theta: float, omega: float
    ) -> float:
        """Net mass flow into the chamber [kg/s] that gives dp/dt = rate (eq. 3 solved)."""
        x = (theta - self._th0) * self._inv_h
        if x < 0.0:
            x = 0.0
        elif x > self._xmax:
            x = self._xmax
        i = int(x)
        if i >= self._nt - 1:
            i = self._nt - 2
        w = x - i
        vt = self._vol
        gt = self._dvdth
        vol = vt[i] + w * (vt[i + 1] - vt[i])
        dvdth = gt[i] + w * (gt[i + 1] - gt[i])
        p_abs = p_bar * PA_PER_BAR + self._patm
        return (vol * rate_bar_s * PA_PER_BAR / self._kappa + p_abs * dvdth * omega) / self._rt

    def chamber_exact(self, theta: float) -> tuple[float, float]:
        """(V [m^3], dV/dtheta [m^3/rad]) from the twin's functions (no table)."""
        mech = self.plant.mechanism
        mus = self.plant.muscle
        s = contraction_m(theta, mech)
        return volume_m3(s, mus), dvolume_ds_m2(s, mus) * moment_arm_m(theta, mech)

    def flux_coefficients(self, p_bar: float) -> tuple[float, float]:
        """(Phi_fill, Phi_vent) [kg/(s m^2)]: mass flux per effective area at pressure p."""
        p = p_bar * PA_PER_BAR + self._patm
        return self._flux(self._ps, p), self._flux(p, self._patm)

    def _flux(self, up: float, down: float) -> float:
        """``twin.valve.mass_flow_kg_s`` for a unit area, its constants taken once at
        construction (per tick: two calls instead of four; a test holds them equal)."""
        if not up > down:
            return 0.0
        pr = down / up
        if pr < self._bcrit:
            pr = self._bcrit
        q = pr**self._inv_kappa
        v = self._psi_k * (q * q - pr * q)
        return up * math.sqrt(v) * self._inv_sqrt_rt if v > 0.0 else 0.0

    def spool_for_flow(self, mdot: float, p_bar: float) -> tuple[float, bool]:
        """(xi, beyond): the spool position in [-1, 1] whose net flow at pressure p is
        ``mdot`` [kg/s], and whether ``mdot`` lies beyond what the valve delivers at p
        (xi is then the end position). A query: changes nothing."""
        cf, cv = self.flux_coefficients(p_bar)
        if cf < self._cf_min:
            cf = self._cf_min
        if cv < self._cv_min:
            cv = self._cv_min
        af = self._af
        av = self._av
        n = self._n
        lo = 0
        hi = n - 1
        q_lo = af[lo] * cf - av[lo] * cv
        q_hi = af[hi] * cf - av[hi] * cv
        if mdot <= q_lo:
            return -1.0, mdot < q_lo
        if mdot >= q_hi:
            return 1.0, mdot > q_hi
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            q = af[mid] * cf - av[mid] * cv
            if q <= mdot:
                lo = mid
                q_lo = q
            else:
                hi = mid
                q_hi = q
        xi = self._xi
        dq = q_hi - q_lo
        if dq <= 0.0:
            return xi[lo], False
        return xi[lo] + (xi[hi] - xi[lo]) * (mdot - q_lo) / dq, False

    # ----------------------------------------------------------------- per tick
    def step(
        self, p_d: float, p_d_dot: float, p_bar: float, theta: float, omega: float, dt: float
    ) -> float:
        """Valve volts for demand p_d [bar] (rate p_d_dot [bar/s]) at measured p [bar].

        theta [rad] and omega [rad/s] (estimated) give the volume change of the chamber;
        ``dt`` [s] is the interval since the previous step.
        """
        e = p_d - p_bar
        kp = self.kp
        kpki = self._kpki
        if self.stall_guard_s > 0.0:
            if dt > self._gap_dt:
                self._guard_left_s = self.stall_guard_s
                self._kp_guard = kp if kp * dt < 1.0 else 1.0 / dt
            elif self._guard_left_s > 0.0:
                self._guard_left_s -= dt
            if self._guard_left_s > 0.0:
                kp = self._kp_guard
                kpki = kp * self.ki
        r = p_d_dot + kp * e + kpki * self.z_bar_s
        mdot = self.required_mass_flow(r, p_bar, theta, omega)
        if mdot != mdot:  # a NaN input (the supervisor faults on it): the safe voltage,
            # said explicitly (the bisection would turn NaN into an end position)
            xi = mdot
            u = self.plant.valve.safe_voltage_V
            self.saturated = True
        else:
            xi, self.saturated = self.spool_for_flow(mdot, p_bar)
            u = self.volts_for_xi(xi)
            if self._kpki > 0.0 and not (self.saturated and (e > 0.0) == (xi > 0.0)):
                z = self.z_bar_s + e * (dt if dt < self.T_max else self.T_max)
                zm = self._zmax
                self.z_bar_s = zm if z > zm else (-zm if z < -zm else z)
        self.r_bar_s = r
        self.mdot_kg_s = mdot
        self.xi = xi
        self.u_volts = u
        return u

    def reset(self) -> None:
        """Forget the integral and any stall guard (bumpless start, after a fault)."""
        self.z_bar_s = 0.0
        self._guard_left_s = 0.0

    def hold_volts(self, p_bar: float, theta: float) -> float:
        """Voltage that holds pressure p at rest (leakage balanced): for tests and start-up."""
        return self.volts_for_xi(self.spool_for_flow(0.0, p_bar)[0])

