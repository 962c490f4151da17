"""The whole run-time controller: velocity estimate, outer angle loop, feedforward, inner
pressure loop. One :meth:`Cascade.step` per tick, allocation-free.

    theta ──► VelocityEstimator ──► omega_est
    r, r', r'' ──► Feedforward ──► u_ff, u_ff'
    (r, theta, u_ff) ──► outer (HinfController | PidController) ──► p_demand (clamped,
                                                       anti-windup), p_demand'
    (p_demand, p_demand', p, theta, omega_est) ──► PressureController ──► valve volts

Units: rad, rad/s, bar gauge, bar/s, volts. The outer loop's pressure demand is clamped
to what the actuator can realise at the measured angle (:mod:`pam_rt.control.limits`:
the muscle's slack pressure below, the supply above), inside ``settings.pressure_min_bar
.. pressure_max_bar``; the valve voltage to the valve's command range (0..10 V).
"""

from __future__ import annotations

import struct

import numpy as np

from pam_rt.control.errors import ControllerError
from pam_rt.control.feedforward import Feedforward, HysteresisCompensation, make_feedforward
from pam_rt.control.gaps import MAX_GAP_S
from pam_rt.control.hinf import HinfController
from pam_rt.control.limits import DemandLimits
from pam_rt.control.pid import PidController
from pam_rt.control.pressure import PressureController
from pam_rt.control.velocity import VelocityEstimator
from pam_rt.files.controller import ControllerFile
from pam_rt.files.model_set import ModelSet
from pam_rt.model.params import PlantParams
from pam_rt.settings.control import ControlSettings

__all__ = ["Cascade", "STATE_VECTOR_LEN"]

#: Length of the array :meth:`Cascade.state_vector` fills (unused slots are NaN).
STATE_VECTOR_LEN = 8


class Cascade:
    """Cascade(plant, settings, period_s, controller=, model_set=): the loop's controller.

    Takes loaded objects and reads no file (:func:`pam_rt.control.factory.build_cascade`
    loads what ``settings`` names): ``controller`` (needed by outer ``hinf``; its nominal
    model serves feedforward ``nominal``) and ``model_set`` (needed by feedforward
    ``scheduled``, and by ``nominal`` without a controller). ``*_source`` name them in
    errors (default: the paths in ``settings``). ``max_gap_s`` [s]: the longest tick
    interval the laws precompute their catch-up for (``loop.max_gap_s``). Raises
    :class:`ControllerError`
    (wrong sample time, unstable Ks, non-finite matrices, unknown feedback, a missing
    controller, a feedforward the model set cannot support) before anything runs.

    After :meth:`step`: ``p_demand`` [bar], ``p_demand_dot`` [bar/s], ``omega_est``
    [rad/s], ``u_ff`` [bar], ``u_valve`` [V], ``saturated`` (pressure demand clamped).
    """

    def __init__(
        self,
        plant: PlantParams,
        settings: ControlSettings,
        period_s: float,
        *,
        controller: ControllerFile | None = None,
        model_set: ModelSet | None = None,
        controller_source: str | None = None,
        model_set_source: str | None = None,
        max_gap_s: float = MAX_GAP_S,
    ):
        self.plant = plant
        self.settings = settings
        self.period_s = float(period_s)
        if not self.period_s > 0.0:
            raise ControllerError("<cascade>", "", f"period must be > 0, got {period_s}")
        s = settings
        ctl_src = controller_source if controller_source is not None else str(s.controller)
        ms_src = model_set_source if model_set_source is not None else str(s.model_set)
        if s.outer == "hinf":
            if controller is None:
                raise ControllerError(ctl_src, "", "outer 'hinf' needs its controller file")
            self.outer: HinfController | PidController = HinfController(
                controller, self.period_s, s.pressure_min_bar, s.pressure_max_bar,
                source=ctl_src, max_gap_s=max_gap_s, ks_conditioning=s.ks_conditioning,
            )
        elif s.outer == "pid":
            self.outer = PidController(
                s.pid, self.period_s, s.pressure_min_bar, s.pressure_max_bar, max_gap_s
            )
        else:  # pragma: no cover - the schema's Literal stops this
            raise ControllerError("<settings>", "control.outer", f"unknown outer loop {s.outer!r}")
        try:
            self.limits = DemandLimits(
                plant, s.pressure_min_bar, s.pressure_max_bar,
                s.slack_margin_bar if s.slack_limit else None, s.supply_margin_bar,
            )
        except ValueError as exc:
            raise ControllerError("<settings>", "control", str(exc)) from None
        self.outer.hi = self.limits.upper
        self.controller_file = controller
        self.model_set = model_set
        nominal = None
        if controller is not None:
            nominal = (controller.nominal.j, controller.nominal.c, controller.nominal.k)
        hyst = (HysteresisCompensation(plant, self.period_s, s.feedforward_hysteresis_gain)
                if s.feedforward_hysteresis else None)
        self.ff: Feedforward = make_feedforward(
            s.feedforward, nominal=nominal, model_set=model_set, source=ms_src, hysteresis=hyst
        )
        self.velocity = VelocityEstimator(
            self.period_s, s.velocity_cutoff_hz, s.velocity_damping, max_gap_s
        )
        self.inner = PressureController(
            plant, s.pressure_gain_per_s, s.flux_floor_bar, s.pressure_integral_per_s,
            self.period_s, stall_guard_s=s.stall_guard_s,
        )
        # active damping: H-infinity only (the PID's derivative gain is its own velocity
        # term); faded out towards atmosphere, where the vent cannot follow it
        self.kv = float(s.damping_bar_s_per_rad) if s.outer == "hinf" else 0.0
        self._kv_fade = float(s.damping_fade_bar)
        self.safe_voltage = plant.valve.safe_voltage_V
        self.p_demand = 0.0
        self.p_demand_dot = 0.0
        self.omega_est = 0.0
        self.u_ff = 0.0
        self.u_valve = self.safe_voltage
        self.saturated = False
        self.pack_states = self._state_packer()

    def _state_packer(self):
        """``pack_states(buf, offset)``: :meth:`state_vector`'s meaningful entries as
        float64 into a byte buffer with one ``struct.pack_into`` (the loop's telemetry
        record; the NaN padding after them is the caller's): cheaper per tick than
        filling a numpy array element by element."""
        outer = self.outer
        vel = self.velocity
        hinf = isinstance(outer, HinfController)
        n_outer = outer.n + 1 if hinf else 2
        if n_outer + 2 > STATE_VECTOR_LEN:  # as state_vector: the outer states do not fit
            pk2 = struct.Struct("<2d").pack_into

            def pack_velocity(buf, offset: int) -> None:
                pk2(buf, offset, vel.x1, vel.x2)

            return pack_velocity
        pk = struct.Struct(f"<{n_outer + 2}d").pack_into
        if hinf:
            xk = outer.xk  # mutated in place by step/reset: the same list for good

            def pack_hinf(buf, offset: int) -> None:
                pk(buf, offset, *xk, outer.xw, vel.x1, vel.x2)

            return pack_hinf

        def pack_pid(buf, offset: int) -> None:
            pk(buf, offset, outer.xi, outer.d, vel.x1, vel.x2)

        return pack_pid

    @property
    def outer_kind(self) -> str:
        return self.settings.outer

    @property
    def feedforward_mode(self) -> str:
        return self.ff.mode

    def reset(self, theta: float, p_bar: float, omega: float = 0.0) -> None:
        """Bumpless start at the measured state: demand = measured p, reference = theta."""
        self.velocity.reset(theta, omega)
        self.inner.reset()
        self.ff.reset()
        u_ff = self.ff.eval(theta, 0.0, 0.0, 0.0)
        self.outer.lo = self.limits.lower(theta)
        self.outer.reset(theta, theta, p_bar, u_ff)
        self.p_demand = self.outer.u
        self.p_demand_dot = 0.0
        self.omega_est = omega
        self.u_ff = u_ff
        self.saturated = False

    def step(
        self, r: float, rd: float, rdd: float, theta: float, p_bar: float, dt: float
    ) -> float:
        """One tick: valve volts from reference (r, r', r'') and measured theta, p.

        ``dt`` [s] is the actual interval since the previous step (the executor's
        ``dt``: a multiple of the period after skipped slots); every law advances by it.
        """
        omega = self.velocity.step(theta, dt)
        ff = self.ff
        # feedforward plus active damping: both enter the demand ahead of its clamp, so
        # the outer loop's anti-windup sees them
        kv = self.kv
        if p_bar < self._kv_fade:
            kv *= (p_bar if p_bar > 0.0 else 0.0) / self._kv_fade
        u_ff = ff.eval(r, rd, rdd, dt) - kv * (omega - rd)
        outer = self.outer
        outer.lo = self.limits.lower(theta)
        p_d = outer.step(r, theta, u_ff, dt)
        sat = outer.saturated
        p_d_dot = outer.demand_dot + (0.0 if sat else ff.u_ff_dot)
        u = self.inner.step(p_d, p_d_dot, p_bar, theta, omega, dt)
        self.p_demand = p_d
        self.p_demand_dot = p_d_dot
        self.omega_est = omega
        self.u_ff = u_ff
        self.u_valve = u
        self.saturated = sat
        return u

    def state_vector(self, out: np.ndarray) -> int:
        """Fill ``out[:8]``: outer states, then the velocity filter's (theta, omega); NaN pads.

        H-infinity: [xk_1..xk_n, xw, x1, x2]; PID: [integral, derivative, x1, x2].
        Returns the number of meaningful entries.
        """
        m = min(len(out), STATE_VECTOR_LEN)
        for i in range(m):
            out[i] = np.nan
        outer = self.outer
        n_outer = outer.n + 1 if isinstance(outer, HinfController) else 2
        k = 0
        if n_outer + 2 <= m:
            k = outer.state_vector(out, 0)
        if k + 2 <= m:
            out[k] = self.velocity.x1
            out[k + 1] = self.velocity.x2
            k += 2
        return k
