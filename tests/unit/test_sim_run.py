"""The paper's experiment on the twin (lockstep) and ``pam-rt sim-run``."""

from __future__ import annotations

import json

import pytest
import yaml

from pam_rt.analysis.simrun import parse_perturb, run_sim
from pam_rt.cli import main
from pam_rt.files.trajectory import load_trajectory
from pam_rt.settings.control import ControlSettings
from tests.paths import REPO_ROOT

PAPER = str(REPO_ROOT / "config" / "trajectories" / "paper.yaml")
SHORT = str(REPO_ROOT / "config" / "trajectories" / "short.yaml")


@pytest.mark.parametrize(
    ("rate", "controller"),
    [(1000.0, "paper_M8_1000hz.yaml"), (250.0, "paper_M8_250hz.yaml")],
)
def test_paper_controller_holds_every_steady_state_within_2_percent(plant, rate, controller):
    """The paper's own claim on hardware (Fig. 15): the 1-DOF design, no feedforward."""
    s = ControlSettings(controller=f"config/controllers/{controller}", feedforward="none")
    res = run_sim(load_trajectory(PAPER, s), plant, s, rate, seed=1)
    m = res.metrics()
    assert len(m["steady_state_rel_error"]) == 10
    assert max(m["steady_state_rel_error"]) < 0.02, m["steady_state_rel_error"]
    # Sanity of the transient figures (the paper: 0.46 rad climb, 0.25 rad descent).
    assert 0.05 < m["max_abs_error_climb"] < 0.8
    assert m["max_overshoot"] < 0.05
    # The valve ended at its safe voltage (SimHal closed).
    assert res.info["valve_after_V"] == plant.valve.safe_voltage_V
    assert res.info["ticks"] == len(res.t)


def test_cli_json_report(capsys):
    rc = main(["sim-run", "--trajectory", SHORT, "--feedforward", "scheduled", "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    for k in (
        "steady_state_rel_error",
        "max_abs_error_climb",
        "max_abs_error_descent",
        "max_velocity_error_accel",
        "max_velocity_error_decel",
        "max_overshoot",
        "speed_factor",
        "speed_factor_cpu",
        "wall_s",
    ):
        assert k in d
    assert len(d["steady_state_rel_error"]) == 3
    # faster than real time per CPU second (the wall-clock factor is the machine's load)
    assert d["speed_factor_cpu"] > 1.0 and d["speed_factor"] > 0.0
    # the configuration's controller (config/sim.yaml), named in the report
    assert d["controller"].endswith("fast_M1_w40_1000hz.yaml")
    assert d["controller_name"] == "fast_M1_w40_1000hz"
    assert max(d["steady_state_rel_error"]) < 0.02
    # both scores, the chosen one (true, the default) at the top level
    assert d["score"] == "true"
    assert set(d["scores"]) == {"true", "measured"}
    assert d["scores"]["true"]["max_abs_error_climb"] == d["max_abs_error_climb"]
    # the measured angle carries sensor noise and the estimate lags: a different figure
    assert (d["scores"]["measured"]["max_velocity_error_accel"]
            != d["scores"]["true"]["max_velocity_error_accel"])


def _config_with_controller(tmp_path, controller: str, rate_hz: float):
    cfg = yaml.safe_load((REPO_ROOT / "config" / "sim.yaml").read_text())
    cfg["calibration_dir"] = str(REPO_ROOT / "calibration")
    cfg["control"]["model_set"] = str(REPO_ROOT / "calibration" / "model_set.yaml")
    cfg["control"]["controller"] = str(REPO_ROOT / "config" / "controllers" / controller)
    cfg["loop"]["rate_hz"] = rate_hz
    cfgp = tmp_path / "sim.yaml"
    cfgp.write_text(yaml.safe_dump(cfg))
    return cfgp


def test_cli_runs_the_configurations_controller_at_its_rate_or_its_sibling(tmp_path, capsys):
    """sim-run compares what the daemon runs: the configuration's controller, outer loop,
    feedforward and rate; at another --rate the same design's <rate>hz file."""
    cfgp = _config_with_controller(tmp_path, "fast_M1_w10_250hz.yaml", 250.0)
    rc = main(["sim-run", "--trajectory", SHORT, "--config", str(cfgp), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["controller_name"] == "fast_M1_w10_250hz" and d["rate_hz"] == 250.0
    assert d["feedforward"] == "scheduled"
    rc = main(["sim-run", "--trajectory", SHORT, "--config", str(cfgp), "--rate", "1000",
               "--score", "measured"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "fast_M1_w10_1000hz" in out and "measured" in out


def test_cli_human_table_and_plot(tmp_path, capsys):
    png = tmp_path / "run.png"
    rc = main(["sim-run", "--trajectory", SHORT, "--rate", "250", "--outer", "pid",
               "--perturb", "force=1.2,friction=0.8,valve=1.2", "--plot", str(png)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "steady states" in out and "speed factor" in out and "perturb" in out
    assert "controller pid" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _bad_model_set_config(tmp_path):
    ms = yaml.safe_load((REPO_ROOT / "calibration" / "model_set.yaml").read_text())
    del ms["static_map"]
    msp = tmp_path / "ms.yaml"
    msp.write_text(yaml.safe_dump(ms))
    cfg = yaml.safe_load((REPO_ROOT / "config" / "sim.yaml").read_text())
    cfg["control"]["model_set"] = str(msp)
    cfg["calibration_dir"] = str(REPO_ROOT / "calibration")  # relative: to the file's folder
    cfg["control"]["controller"] = str(REPO_ROOT / "config" / cfg["control"]["controller"])
    cfgp = tmp_path / "sim.yaml"
    cfgp.write_text(yaml.safe_dump(cfg))
    return cfgp


def test_cli_load_errors_are_clear_and_nothing_runs(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nkind: steps\nstart: 0.1\ndwell_s: 1\ntransition_s: 1\n"
                   "steps:\n  - angle: 0.5\n  - angle: 1.6\n")
    cases = [
        (["--trajectory", str(bad)], "steps[1].angle: angle 1.6 rad is outside the soft"),
        (["--trajectory", SHORT, "--rate", "250", "--controller",
          "config/controllers/paper_M8_1000hz.yaml"], "designed for 1000 Hz, not 250 Hz"),
        (["--trajectory", SHORT, "--rate", "123"], "fast_M1_w40_123hz.yaml is no such design"),
        (["--trajectory", SHORT, "--controller", str(tmp_path / "none.yaml")],
         "controller file not found"),
        (["--trajectory", SHORT, "--perturb", "mass=2"], "--perturb item 'mass=2'"),
        (["--trajectory", SHORT, "--feedforward", "scheduled", "--config",
          str(_bad_model_set_config(tmp_path))], "static pressure-angle map"),
    ]
    for argv, words in cases:
        rc = main(["sim-run", *argv, "--json"])
        out = capsys.readouterr().out
        assert rc == 1, argv
        d = json.loads(out)
        assert set(d) == {"error"}, argv  # one error line, no report
        assert words in d["error"], (argv, d["error"])


def test_parse_perturb():
    p = parse_perturb("force=1.2, friction=0.8,valve=1.2")
    assert (p.force_scale, p.friction_scale, p.valve_area_scale) == (1.2, 0.8, 1.2)
    assert parse_perturb(None).force_scale == 1.0
    for bad in ("force", "force=x", "force=-1", "valve=inf"):
        with pytest.raises(ValueError):
            parse_perturb(bad)


def test_cli_corners_reports_every_plant_corner(capsys):
    rc = main(["sim-run", "--trajectory", SHORT, "--rate", "250", "--outer", "pid",
               "--feedforward", "scheduled", "--corners", "0.2", "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    corners = d["corners"]
    assert len(corners) == 10  # 8 of force, friction, valve area; 2 of valve offset/leakage
    assert {(c["perturb"]["force"], c["perturb"]["friction"], c["perturb"]["valve"])
            for c in corners[:8]} == {(a, b, c) for a in (0.8, 1.2) for b in (0.8, 1.2)
                                      for c in (0.8, 1.2)}
    assert {(c["perturb"]["offset_V"], c["perturb"]["leakage"]) for c in corners[8:]} == {
        (-0.1, 1.5), (0.1, 1.5)}
    w = d["worst_corner"]
    assert w["max_abs_error_climb"] == max(c["max_abs_error_climb"] for c in corners)
    assert w["steady_state_rel_error"] == max(max(c["steady_state_rel_error"]) for c in corners)
    rc = main(["sim-run", "--trajectory", SHORT, "--corners", "--perturb", "force=1.1",
               "--json"])
    assert rc == 1 and "exclude" in json.loads(capsys.readouterr().out)["error"]


def test_hysteresis_compensation_tightens_the_paper_design_on_the_short_run(capsys):
    out = {}
    for extra in (["--no-hysteresis"], ["--hysteresis"]):
        rc = main(["sim-run", "--trajectory", SHORT, "--rate", "250", "--feedforward",
                   "scheduled", "--controller", "paper_M8_250hz", *extra, "--json"])
        assert rc == 0
        d = json.loads(capsys.readouterr().out)
        out[extra == ["--hysteresis"]] = max(d["max_abs_error_climb"],
                                             d["max_abs_error_descent"])
        assert d["feedforward_hysteresis"] is (extra == ["--hysteresis"])
    # the Table 3 twin's larger friction element bounds the gain (0.81 measured after the
    # re-fit; the bound was 0.7 on the earlier twin)
    assert out[True] < 0.87 * out[False]


@pytest.mark.slow
def test_save_and_corner_plots_from_a_simulation(tmp_path, capsys):
    """--save writes the export formats (a struct per run in .mat); --corners --plot adds
    the envelope figure next to the run figure."""
    from scipy.io import loadmat

    png, mat = tmp_path / "run.png", tmp_path / "run.mat"
    rc = main(["sim-run", "--trajectory", SHORT, "--rate", "250", "--corners", "--plot",
               str(png), "--save", str(mat), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["figures"] == [str(png), str(tmp_path / "run_corners.png")]
    assert (tmp_path / "run_corners.png").read_bytes()[:4] == b"\x89PNG"
    m = loadmat(mat, simplify_cells=True)
    n = len(d["corners"])
    assert n >= 8  # the mechanical corners at least (the twin adds valve ones)
    assert sorted(k for k in m if not k.startswith("__")) == \
        sorted([f"corner_{i}" for i in range(1, n + 1)] + ["run"])
    run = m["run"]
    assert run["units"]["p_true_bar"] == "bar gauge"
    assert run["theta_true_rad"].shape == run["theta_meas_rad"].shape == run["t_s"].shape
    assert run["meta"]["perturb"]["force"] == 1.0
    assert m["corner_8"]["meta"]["perturb"]["force"] == pytest.approx(1.2)


def test_save_csv_has_a_sidecar_and_a_bad_name_is_refused_before_running(tmp_path, capsys):
    import numpy as np

    out = tmp_path / "s.csv"
    assert main(["sim-run", "--trajectory", SHORT, "--rate", "250", "--save", str(out),
                 "--json"]) == 0
    d = np.genfromtxt(out, delimiter=",", names=True)
    assert {"theta_true_rad", "theta_meas_rad", "omega_est_rad_s", "u_V"} <= set(d.dtype.names)
    meta = json.loads((tmp_path / "s.json").read_text())["meta"]
    assert meta["trajectory"] and "max_abs_error_climb" in meta["metrics"]
    capsys.readouterr()
    for bad in (["--save", str(tmp_path / "s.xlsx")], ["--plot", str(tmp_path / "p.jpg")]):
        assert main(["sim-run", "--trajectory", SHORT, *bad]) != 0
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and not (tmp_path / "s.xlsx").exists()


def test_another_feedforward_drops_the_configured_hysteresis_compensation(sim_settings):
    """The shipped configuration compensates hysteresis on its scheduled feedforward;
    ``--feedforward none`` (the paper's 1-DOF comparison) runs without it instead of
    failing, and ``--hysteresis`` with it is still the cascade's clear error."""
    from pam_rt.analysis.runconfig import control_for_rate
    from pam_rt.control.errors import ControllerError
    from pam_rt.control.factory import build_cascade
    from pam_rt.model.params import load_plant

    assert sim_settings.control.feedforward_hysteresis
    plain = control_for_rate(sim_settings.control, 1000.0, feedforward="none")
    assert plain.feedforward == "none" and not plain.feedforward_hysteresis
    kept = control_for_rate(sim_settings.control, 1000.0, feedforward="scheduled")
    assert kept.feedforward_hysteresis
    asked = control_for_rate(sim_settings.control, 1000.0, feedforward="none",
                             hysteresis=True)
    with pytest.raises(ControllerError, match="needs feedforward 'scheduled'"):
        build_cascade(load_plant(REPO_ROOT / "calibration"), asked, 1e-3)
