"""``pam-rt bench tracking``: random feasible trajectories, nominal and corners."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pam_rt.analysis import tracking_bench as tb
from pam_rt.cli import main
from pam_rt.control.reference import Trajectory
from pam_rt.files.trajectory import load_trajectory, load_trajectory_text
from pam_rt.model.capability import JointCapability
from pam_rt.settings.control import ControlSettings, TrajectoryLimits


@pytest.fixture(scope="module")
def cap(plant):
    return JointCapability.from_plant(plant, 4.0)


def test_random_trajectories_are_seeded_feasible_and_follow_the_distribution(cap):
    lim = TrajectoryLimits()
    a = [tb.random_trajectory(np.random.default_rng(7), lim, cap, "x") for _ in range(2)]
    assert a[0] == a[1]
    rng = np.random.default_rng(1)
    specs = [tb.random_trajectory(rng, lim, cap, f"t{i}") for i in range(20)]
    assert len({s.start for s in specs}) == 20
    steps = [st for s in specs for st in s.steps]
    assert all(len(s.steps) == tb.STEPS for s in specs)
    assert all(tb.TRANSITION_S[0] <= st.transition_s <= tb.TRANSITION_S[1] for st in steps)
    assert all(tb.DWELL_S[0] <= st.dwell_s <= tb.DWELL_S[1] for st in steps)
    angles = [s.start for s in specs] + [st.angle for st in steps]
    assert min(angles) >= lim.angle_min_rad and max(angles) <= lim.angle_max_rad
    # amplitudes across the range: small and large steps both drawn
    amp = [abs(b - a_) for s in specs
           for a_, b in zip([s.start] + [x.angle for x in s.steps[:-1]],
                            [x.angle for x in s.steps], strict=True)]
    assert min(amp) >= tb.MIN_AMPLITUDE_RAD and max(amp) > 0.8
    # every one is what the daemon accepts as it is (and its replay file too)
    for s in specs:
        back = load_trajectory_text(tb.trajectory_yaml(s), ControlSettings(), "r", cap)
        assert back.notes == () and back.steps == s.steps and back.start == s.start
        Trajectory.build(back, 0.0, ControlSettings(), cap)


def test_corners_and_perturb_spec():
    from pam_rt.analysis.simrun import parse_perturb

    cs = tb.corners(0.2)
    assert len(cs) == 10  # 2^3 mechanical, 2 valve (offset and leakage)
    assert tb.perturb_spec(cs[0]) == "force=0.8,friction=0.8,valve=0.8"
    assert tb.perturb_spec(tb.Perturb()) == ""
    # what the worst case's replay line gives sim-run is the corner it ran
    assert all(parse_perturb(tb.perturb_spec(c)) == c for c in cs)


def test_statistics():
    s = tb.statistics([float(x) for x in range(101)] + [float("nan")])
    assert s == {"median": 50.0, "p95": 95.0, "max": 100.0}


def test_cli_two_trajectories_no_corners_in_process(tmp_path, capsys):
    worst = tmp_path / "worst.yaml"
    rc = main(["bench", "tracking", "--n", "2", "--no-corners", "--jobs", "1", "--rate",
               "250", "--worst-out", str(worst), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["runs"] == 2 and d["corners"] == 0 and d["rate_hz"] == 250.0
    assert d["controller_name"] == "fast_M1_w40_250hz"
    for k in ("max_abs_error_rad", "max_overshoot_rad", "max_velocity_error_rad_s",
              "steady_state_rel_error"):
        assert set(d[k]) == {"median", "p95", "max"}
        assert d[k]["median"] <= d[k]["p95"] <= d[k]["max"]
        assert d["nominal"][k] == d[k]  # nominal only: the same runs
    assert 0.0 < d["max_abs_error_rad"]["max"] < 0.2
    # the worst trajectory replays with sim-run to the same figure
    assert d["worst"]["max_abs_error_rad"] == d["max_abs_error_rad"]["max"]
    load_trajectory(worst, ControlSettings())
    argv = d["worst"]["replay"].split()[1:]
    assert argv[0] == "sim-run"
    rc = main([*argv, "--json"])
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    assert r["max_abs_error"] == pytest.approx(d["worst"]["max_abs_error_rad"], rel=1e-12)


def test_cli_refuses_bad_arguments_in_one_line(capsys):
    for argv, words in ((["--n", "0"], "--n must be"), (["--jobs", "0"], "--jobs must be"),
                        (["--corners", "1.5"], "--corners fraction"),
                        (["--rate", "123"], "no such design")):
        rc = main(["bench", "tracking", *argv, "--json"])
        assert rc == 1
        assert words in json.loads(capsys.readouterr().out)["error"]
