"""Host stalls in lockstep (``sim-run --stalls``): the valve holds its last command, the
loop skips the missed slots and the next tick advances by the whole interval."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pam_rt.analysis.simrun import run_sim
from pam_rt.analysis.stalls import StallSpec, parse_stalls
from pam_rt.cli import main
from pam_rt.control.cascade import Cascade
from pam_rt.files.trajectory import load_trajectory
from pam_rt.hal.sim import SimHal
from pam_rt.settings.control import ControlSettings
from pam_rt.settings.sim import SimSettings
from tests.paths import REPO_ROOT

SHORT = str(REPO_ROOT / "config" / "trajectories" / "short.yaml")
CTL = ControlSettings(controller=str(REPO_ROOT / "config" / "controllers"
                                     / "fast_M1_w10_250hz.yaml"),
                      model_set=str(REPO_ROOT / "calibration" / "model_set.yaml"),
                      feedforward="scheduled")


def test_parse_stalls():
    assert parse_stalls("30:100") == StallSpec(30, 100.0, None)
    assert parse_stalls("3:12.5:7") == StallSpec(3, 12.5, 7)
    assert parse_stalls(None) is None
    for bad in ("30", "x:100", "3:0", "3:-1", "-1:100", "3:100:x", "1:2:3:4", "3:nan"):
        with pytest.raises(ValueError, match="--stalls"):
            parse_stalls(bad)


def test_schedule_is_seeded_and_never_overlaps():
    sp = StallSpec(20, 100.0)
    a = sp.schedule(20000, 1e-3, seed=1)
    assert a == sp.schedule(20000, 1e-3, seed=1) != sp.schedule(20000, 1e-3, seed=2)
    starts = sorted(a)
    assert len(starts) == 20 and set(a.values()) == {100}
    assert all(b - s > 100 for s, b in zip(starts, starts[1:], strict=False))
    with pytest.raises(ValueError, match="do not fit"):
        StallSpec(300, 100.0).schedule(20000, 1e-3, seed=1)


def test_advance_holds_the_valve_as_the_plant_would_over_the_missed_periods(plant):
    a = SimHal(plant, SimSettings(clock="virtual", initial_angle_rad=0.5), 1e-3)
    b = SimHal(plant, SimSettings(clock="virtual", initial_angle_rad=0.5), 1e-3)
    out = np.zeros(2)
    with a, b:
        for h in (a, b):
            h.read(out)
            h.write(7.0)
        a.advance(50)
        for _ in range(50):
            b.read(out)  # each read advances one period with the held 7 V
        assert a.twin.t == pytest.approx(b.twin.t) == pytest.approx(0.05)
        assert a.twin.theta == pytest.approx(b.twin.theta, abs=1e-6)
        assert a.twin.p_bar == pytest.approx(b.twin.p_bar, abs=1e-6)
        assert a.n_writes == 2  # open's safe write and ours: a stall writes nothing


def test_closed_loop_with_stalls_skips_slots_and_steps_the_laws_by_the_interval(
        plant, monkeypatch):
    """Lockstep, the short trajectory at 250 Hz, 4 stalls of 100 ms."""
    dts: list[float] = []
    real = Cascade.step

    def spy(self, r, rd, rdd, theta, p_bar, dt):
        dts.append(dt)
        return real(self, r, rd, rdd, theta, p_bar, dt)

    spec = load_trajectory(SHORT, CTL)
    base = run_sim(spec, plant, CTL, 250.0, seed=3)
    monkeypatch.setattr(Cascade, "step", spy)
    res = run_sim(spec, plant, CTL, 250.0, seed=3, stalls=StallSpec(4, 100.0))
    period = 1.0 / 250.0
    assert res.info["stalls"] == 4 and res.info["missed_slots"] == 4 * 25
    assert res.info["ticks"] == len(res.t) == len(base.t) - 100 == len(dts)
    gaps = np.diff(res.t)
    assert np.count_nonzero(gaps > 1.5 * period) == 4
    assert np.allclose(gaps[gaps > 1.5 * period], 26 * period)
    # the laws were handed the whole interval after each stall, one period otherwise
    d = np.array(dts)
    assert np.count_nonzero(np.isclose(d, 26 * period)) == 4
    assert np.count_nonzero(np.isclose(d, period)) == len(d) - 4
    # the loop recovers: still tracking, the valve ends safe
    m, m0 = res.metrics(), base.metrics()
    assert m["max_abs_error"] < max(4.0 * m0["max_abs_error"], 0.05), (m, m0)
    assert max(m["steady_state_rel_error"]) < 0.02
    assert res.info["valve_after_V"] == plant.valve.safe_voltage_V


def test_cli_stalls_json(capsys):
    rc = main(["sim-run", "--trajectory", SHORT, "--rate", "250", "--stalls", "3:40:5",
               "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stalls"] == {"count": 3, "duration_ms": 40.0, "seed": 5}
    assert d["missed_slots"] == 30
    rc = main(["sim-run", "--trajectory", SHORT, "--stalls", "1000:100", "--json"])
    assert rc == 1 and "do not fit" in json.loads(capsys.readouterr().out)["error"]


@pytest.mark.slow  # three 60 s runs in lockstep: about 6 s of CPU
def test_paper_trajectory_under_30_stalls_of_100_ms_stays_within_0p03_rad(
        plant, sim_settings, trajectories_dir):
    """The shipped configuration on the paper trajectory: within 0.012 rad without stalls;
    with 30 host stalls of 100 ms (seed 0: two of them back to back in the dwell at
    0.95 rad) within 0.03 rad, the stall-free error of the earlier, slower design (0.027).
    A stall holds the valve, so the error it leaves is set by the held command, not by
    how well the loop tracks otherwise: the ratio to the stall-free run is 2.5x here.
    Without the stall guard the correction after the first stall is held through the
    second and overshoots (more than twice the error)."""
    import dataclasses

    from pam_rt.analysis.runconfig import control_for_rate

    ctl = control_for_rate(sim_settings.control, 1000.0)
    assert ctl.stall_guard_s > 0.0  # the shipped configuration guards
    spec = load_trajectory(trajectories_dir / "paper.yaml", ctl.trajectory)
    start = sim_settings.hal.sim.initial_angle_rad
    stalls = StallSpec(30, 100.0, 0)

    def err(c, st):
        return run_sim(spec, plant, c, 1000.0, seed=0, initial_angle_rad=start,
                       stalls=st).metrics()["max_abs_error"]

    e0 = err(ctl, None)
    e1 = err(ctl, stalls)
    e_off = err(dataclasses.replace(ctl, stall_guard_s=0.0), stalls)
    print(f"no stalls {e0:.4f} rad; stalls {e1:.4f} ({e1 / e0:.2f}x); guard off {e_off:.4f}")
    assert e0 < 0.012
    assert e1 < 0.03
    assert e_off > 2.0 * e1
