"""The paper's Section 4 experiment on the twin, in lockstep (what ``pam-rt sim-run`` runs).

One tick, as in the real loop: SimHal.read (the virtual clock advances the plant one
period with the last written voltage, then samples the transducers) -> calibration
(volts -> bar, rad) -> trajectory sample -> Cascade.step -> SimHal.write. The twin may
be perturbed (``Perturb``); the controller always uses the calibration/ model.

Recorded per tick (preallocated arrays): reference r, r'; the joint's true angle and
velocity (the twin's state: the metrics measure where the arm *is*, not the sensor
noise); the measured angle and pressure; the estimated velocity; the pressure demand;
the valve voltage.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pam_rt.analysis.metrics import tracking_metrics
from pam_rt.analysis.stalls import StallSpec
from pam_rt.calibration import SensorCalibration
from pam_rt.control.factory import build_cascade
from pam_rt.control.reference import Trajectory
from pam_rt.files.controller import ControllerFile
from pam_rt.files.model_set import ModelSet
from pam_rt.files.trajectory import TrajectorySpec
from pam_rt.hal.base import AI_ANGLE, AI_PRESSURE, N_AI
from pam_rt.hal.sim import SimHal
from pam_rt.model.capability import JointCapability
from pam_rt.model.params import PlantParams
from pam_rt.model.perturb import Perturb
from pam_rt.settings.control import ControlSettings
from pam_rt.settings.sim import SimSettings

__all__ = ["SimRunResult", "run_sim", "parse_perturb", "RUN_KEYS", "SCORES"]

#: Progress callback period, ticks.
PROGRESS_EVERY = 2000
#: The keys of :attr:`SimRunResult.info` that say what was run (in report order).
RUN_KEYS = ("outer", "feedforward", "feedforward_hysteresis", "feedforward_hysteresis_gain",
            "controller", "controller_name", "rate_hz", "seed", "perturb")
#: What a run's metrics may score: the twin's true state, or what the loop measured
#: (angle) and estimated (velocity), as the daemon's recorded runs are scored.
SCORES = ("true", "measured")


@dataclass
class SimRunResult:
    """Signals of one run (arrays of equal length) and its timing."""

    traj: Trajectory
    t: np.ndarray
    r: np.ndarray
    rd: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    theta_meas: np.ndarray
    omega_est: np.ndarray
    p: np.ndarray
    p_meas: np.ndarray
    p_demand: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    rate_hz: float
    wall_s: float
    info: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1]) if self.t.size else 0.0

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.duration_s / self.wall_s if self.wall_s > 0.0 else math.inf

    @property
    def speed_factor_cpu(self) -> float:
        """Simulated seconds per CPU second of this process (insensitive to other load)."""
        cpu = self.info.get("cpu_s", 0.0)
        return self.duration_s / cpu if cpu > 0.0 else math.inf

    def metrics(self, score: str = "true") -> dict:
        """The paper's metrics against the executed reference, scoring the twin's ``true``
        state (where the arm is) or, as the daemon's runs do, the ``measured`` angle and
        the estimated velocity."""
        if score == "true":
            return tracking_metrics(self.traj, self.t, self.r, self.rd, self.theta, self.omega)
        if score == "measured":
            return tracking_metrics(self.traj, self.t, self.r, self.rd, self.theta_meas,
                                    self.omega_est)
        raise ValueError(f"score must be 'true' or 'measured', got {score!r}")


def parse_perturb(text: str | None) -> Perturb:
    """``force=1.2,friction=0.8,valve=1.2,offset=-0.1,leakage=1.5`` -> Perturb.

    ``offset`` is the valve null offset in V (within +-2), the others are factors in
    (0, 10]. ValueError naming the bad item.
    """
    if not text:
        return Perturb()
    names = {"force": "force_scale", "friction": "friction_scale", "valve": "valve_area_scale",
             "leakage": "leakage_scale", "offset": "valve_offset_V"}
    kw: dict[str, float] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise ValueError(
                f"--perturb item {item!r}: expected NAME=FACTOR with NAME one of "
                f"{', '.join(names)}"
            )
        try:
            x = float(val)
        except ValueError:
            raise ValueError(f"--perturb item {item!r}: {val!r} is not a number") from None
        if key == "offset":
            if not (math.isfinite(x) and -2.0 <= x <= 2.0):
                raise ValueError(f"--perturb item {item!r}: offset must be in [-2, 2] V")
        elif not (math.isfinite(x) and 0.0 < x <= 10.0):
            raise ValueError(f"--perturb item {item!r}: factor must be in (0, 10]")
        kw[names[key]] = x
    return Perturb(**kw)


def run_sim(
    trajectory: TrajectorySpec | Trajectory,
    plant: PlantParams,
    settings: ControlSettings,
    rate_hz: float,
    *,
    seed: int = 0,
    perturb: Perturb | None = None,
    initial_angle_rad: float = 0.0,
    controller: ControllerFile | None = None,
    model_set: ModelSet | None = None,
    tail_s: float = 0.0,
    progress: Callable[[float, float], None] | None = None,
    capability: JointCapability | None = None,
    stalls: StallSpec | None = None,
) -> SimRunResult:
    """Run the cascade on the twin for the trajectory (plus ``tail_s``) in lockstep.

    ``trajectory``: a spec (built with a lead-in from the measured start angle) or a
    ready :class:`Trajectory`. Construction errors (controller, model set, feedforward)
    raise before the twin moves. ``progress(t_sim, t_total)`` is called every
    :data:`PROGRESS_EVERY` ticks. With ``capability`` the lead-in from the measured
    angle is checked (or, ``time_scale: auto``, stretched) as the daemon's ``start`` does.
    ``stalls``: host stalls (:mod:`pam_rt.analysis.stalls`, seeded by ``stalls.seed`` or
    ``seed``): the valve holds, the missed slots are skipped, the next tick gets their dt;
    only the ticks that ran are recorded, as the daemon records them.
    """
    if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
    period = 1.0 / rate_hz
    cascade = build_cascade(plant, settings, period, controller=controller, model_set=model_set)
    cal = SensorCalibration.from_params(plant.sensors)
    sim = SimSettings(
        clock="virtual",
        seed=seed,
        initial_angle_rad=initial_angle_rad,
        perturb=perturb if perturb is not None else Perturb(),
    )
    hal = SimHal(plant, sim, period)
    tw = hal.twin
    raw = np.zeros(N_AI)
    with hal:
        hal.read(raw)
        th_m = cal.angle_rad(float(raw[AI_ANGLE]))
        p_m = cal.pressure_bar(float(raw[AI_PRESSURE]))
        if isinstance(trajectory, Trajectory):
            traj = trajectory
        else:
            traj = Trajectory.build(trajectory, th_m, settings if capability else None,
                                    capability)
        total = traj.duration_s + tail_s
        n = int(math.floor(total * rate_hz + 1e-9)) + 1
        rec = np.empty((12, n))
        (t_a, r_a, rd_a, th_a, om_a, thm_a, ome_a, p_a, pm_a, pd_a, u_a, sat_a) = rec
        cascade.reset(th_m, p_m)
        sched = stalls.schedule(n, period, seed) if stalls is not None else {}
        sample, step = traj.sample, cascade.step
        read, write, advance = hal.read, hal.write, hal.advance
        pconv, aconv = cal.pressure_bar, cal.angle_rad
        t0 = time.perf_counter()
        c0 = time.process_time()
        k = 0  # ticks run (recorded)
        j = 0  # slot: the tick's time is j periods
        dt = period
        while j < n:
            t = j * period
            r, rd, rdd = sample(t)
            u = step(r, rd, rdd, th_m, p_m, dt)
            write(u)
            t_a[k] = t
            r_a[k] = r
            rd_a[k] = rd
            th_a[k] = tw.theta
            om_a[k] = tw.omega
            thm_a[k] = th_m
            ome_a[k] = cascade.omega_est
            p_a[k] = tw.p_bar
            pm_a[k] = p_m
            pd_a[k] = cascade.p_demand
            u_a[k] = u
            sat_a[k] = cascade.saturated
            if progress is not None and k % PROGRESS_EVERY == 0:
                progress(t, total)
            k += 1
            miss = sched.get(j, 0)
            if miss:  # a host stall: the valve holds u, the loop skips `miss` slots
                advance(miss)
            j += 1 + miss
            dt = (1 + miss) * period
            read(raw)
            th_m = aconv(float(raw[AI_ANGLE]))
            p_m = pconv(float(raw[AI_PRESSURE]))
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
    info = {
        # What the valve was left at once the HAL closed (its safe voltage).
        "valve_after_V": hal.last_written,
        "outer": settings.outer,
        "feedforward": settings.feedforward,
        "feedforward_hysteresis": settings.feedforward_hysteresis,
        "feedforward_hysteresis_gain": settings.feedforward_hysteresis_gain,
        "controller": settings.controller if settings.outer == "hinf" else None,
        "controller_name": (cascade.controller_file.name
                            if settings.outer == "hinf" and cascade.controller_file is not None
                            else settings.outer),
        "rate_hz": rate_hz,
        "seed": seed,
        "perturb": {
            "force": sim.perturb.force_scale,
            "friction": sim.perturb.friction_scale,
            "valve": sim.perturb.valve_area_scale,
            "leakage": sim.perturb.leakage_scale,
            "offset_V": sim.perturb.valve_offset_V,
        },
        "ticks": k,
        "missed_slots": n - k,
        "stalls": len(sched),
        "cpu_s": cpu,
        "saturated_ticks": int(np.count_nonzero(sat_a[:k])),
    }
    return SimRunResult(
        traj=traj,
        t=t_a[:k],
        r=r_a[:k],
        rd=rd_a[:k],
        theta=th_a[:k],
        omega=om_a[:k],
        theta_meas=thm_a[:k],
        omega_est=ome_a[:k],
        p=p_a[:k],
        p_meas=pm_a[:k],
        p_demand=pd_a[:k],
        u=u_a[:k],
        saturated=sat_a[:k].astype(bool),
        rate_hz=rate_hz,
        wall_s=wall,
        info=info,
    )
