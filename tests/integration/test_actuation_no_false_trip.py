"""Actuation supervision does not trip on healthy runs of the twin: the paper's
trajectory, the fast strokes (0.7 rad in 1 s), the +-20 % corners, at 1 kHz and 250 Hz.

Each run is the lockstep experiment of ``sim-run`` (:func:`run_sim`); its recorded valve
command, pressure demand and measured pressure are replayed through the loop's
:class:`ActuationWatch` with the ``safety:`` defaults, tick by tick as the loop feeds it.
"""

from __future__ import annotations

import pytest

from pam_rt.analysis.simrun import run_sim
from pam_rt.files.trajectory import load_trajectory
from pam_rt.model.params import load_plant
from pam_rt.model.perturb import Perturb
from pam_rt.runtime.plant_watch import CAUSE_TEXT, ActuationWatch
from pam_rt.settings import SafetySettings, load_settings
from tests.paths import REPO_ROOT

SETTINGS = load_settings(REPO_ROOT / "config" / "sim.yaml")
PLANT = load_plant(SETTINGS.calibration_dir)
SAFETY = SafetySettings()
TRAJ = REPO_ROOT / "config" / "trajectories"
CONTROLLERS = {
    1000.0: REPO_ROOT / "config" / "controllers" / "fast_M1_w10_1000hz.yaml",
    250.0: REPO_ROOT / "config" / "controllers" / "fast_M1_w10_250hz.yaml",
}
CORNERS = [
    Perturb(force_scale=1 + a * 0.2, friction_scale=1 + b * 0.2, valve_area_scale=1 + c * 0.2)
    for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)
]


def watch() -> ActuationWatch:
    vc = PLANT.valve.command
    s = SAFETY
    return ActuationWatch(vc.centre_V, vc.fill_side == "above", s.actuation_deflection_V,
                          s.actuation_error_bar, s.actuation_response_bar, s.actuation_time_s)


def first_trip(res) -> str | None:
    """Replay the run through the watch; the first trip as text, or None."""
    w = watch()
    for t, u, pd, p in zip(res.t.tolist(), res.u.tolist(), res.p_demand.tolist(),
                           res.p_meas.tolist(), strict=True):
        cause = w.update(t, u, pd, p)
        if cause:
            return f"t={t:.3f} s: {CAUSE_TEXT[cause]} (u {u:.2f} V, p {p:.3f}, p_d {pd:.3f} bar)"
    return None


def run(name: str, rate: float, perturb: Perturb = Perturb(), ctl=None):  # noqa: B008
    import dataclasses

    ctl = ctl or dataclasses.replace(SETTINGS.control, controller=str(CONTROLLERS[rate]))
    spec = load_trajectory(TRAJ / f"{name}.yaml", ctl.trajectory)
    return run_sim(spec, PLANT, ctl, rate, perturb=perturb, tail_s=1.0,
                   initial_angle_rad=spec.start)


def test_the_fast_strokes_are_what_they_say():
    spec = load_trajectory(TRAJ / "fast_strokes.yaml", SETTINGS.control.trajectory)
    res = run("fast_strokes", 1000.0)
    assert min(res.r) == pytest.approx(0.2, abs=1e-3) and max(res.r) == pytest.approx(1.3, abs=1e-3)
    assert spec.transition_s == 1.0
    # real strokes: the demand swings by bars, the arm follows
    assert res.p_demand.max() - res.p_demand.min() > 1.0
    assert res.theta.max() > 1.2 and res.theta[-1] < 0.3


@pytest.mark.parametrize("rate", [1000.0, 250.0])
@pytest.mark.parametrize("name", ["fast_strokes", "short"])
def test_no_trip_on_healthy_strokes(name, rate):
    assert first_trip(run(name, rate)) is None


@pytest.mark.slow
@pytest.mark.parametrize("rate", [1000.0, 250.0])
def test_no_trip_on_the_paper_trajectory(rate):
    assert first_trip(run("paper", rate)) is None


@pytest.mark.slow
@pytest.mark.parametrize("rate", [1000.0, 250.0])
@pytest.mark.parametrize("corner", range(len(CORNERS)))
def test_no_trip_on_the_corners(corner, rate):
    assert first_trip(run("fast_strokes", rate, CORNERS[corner])) is None


@pytest.mark.slow
@pytest.mark.parametrize("rate", [1000.0, 250.0])
def test_no_trip_with_the_papers_1dof_design(rate):
    """The rig's set-up: the paper's M8 design without feedforward (the largest lags)."""
    import dataclasses

    hz = "1000hz" if rate == 1000.0 else "250hz"
    ctl = dataclasses.replace(
        SETTINGS.control, feedforward="none", feedforward_hysteresis=False,
        controller=str(REPO_ROOT / "config" / "controllers" / f"paper_M8_{hz}.yaml"))
    for name in ("paper", "fast_strokes"):
        assert first_trip(run(name, rate, ctl=ctl)) is None, name
