"""Top-level settings schema and config/sim.yaml."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from pam_rt.config import ConfigError, from_mapping
from pam_rt.settings import Settings, load_settings
from tests.paths import REPO_ROOT

SIM = REPO_ROOT / "config" / "sim.yaml"


def test_sim_yaml_loads_complete_with_absolute_paths():
    s = load_settings(SIM)
    assert s.loop.rate_hz == 1000.0 and s.period_s == pytest.approx(1e-3)
    assert s.hal.backend == "sim" and s.hal.sim.clock == "realtime"
    assert Path(s.calibration_dir).is_absolute() and Path(s.calibration_dir).is_dir()
    assert Path(s.control.controller).is_absolute() and Path(s.control.controller).exists()
    assert 0.0 <= s.safety.angle_min_rad < s.safety.angle_max_rad <= math.pi / 2
    # every key of the file is stated (complete and commented, not left to defaults)
    raw = yaml.safe_load(SIM.read_text())
    assert set(raw) == {"schema", "calibration_dir", "loop", "rt", "safety", "control", "hal",
                        "daemon"}


def _data():
    return yaml.safe_load(SIM.read_text())


@pytest.mark.parametrize(
    "edit, key, reason",
    [
        (lambda d: d["hal"].update(backend="daqmx"), "hal", "hal.daqmx section is missing"),
        (lambda d: d["hal"].update(backend="usb"), "hal.backend", "must be one of"),
        (lambda d: d["safety"].update(angle_max_rad=1.6), "safety.angle_max_rad", "<= 1.5708"),
        (lambda d: d["safety"].update(angle_min_rad=1.0, angle_max_rad=0.5), "safety",
         "angle_min_rad must be < angle_max_rad"),
        (lambda d: d["loop"].update(rate_hz=0), "loop.rate_hz", ">= 10"),
        (lambda d: d["loop"].update(overrun_budget=0), "loop.overrun_budget", ">= 1"),
        (lambda d: d["loop"].update(late_policy="catch_up"), "loop.late_policy", "one of"),
        (lambda d: d["rt"].update(priority=120), "rt.priority", "<= 99"),
        (lambda d: d["loop"].update(spin_us=900), "loop", "throttled by the kernel"),
        (lambda d: d["loop"].update(max_gap_s=0.001), "loop", "more than one period"),
        (lambda d: d["loop"].update(max_gap_s=0), "loop.max_gap_s", "> 0"),
        (lambda d: d["rt"].update(prio=80), "rt.prio", "unknown key"),
        (lambda d: d["safety"].update(pressure_max_bar=float("nan")), "safety.pressure_max_bar",
         "finite"),
    ],
)
def test_bad_settings_name_the_key(edit, key, reason):
    d = _data()
    edit(d)
    with pytest.raises(ConfigError) as ei:
        from_mapping(d, Settings, source="sim.yaml")
    assert ei.value.key == key
    assert reason in ei.value.reason
    assert str(ei.value).startswith(f"sim.yaml: {key}: ")


def test_defaults_are_a_valid_configuration():
    s = Settings()
    assert s.hal.backend == "sim" and s.hal.sim is not None
    assert s.rt.lock_required is False and s.loop.late_policy == "skip"


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_settings(tmp_path / "nope.yaml")


@pytest.mark.parametrize("key, value", [("angle_min_rad", 0.01), ("angle_max_rad", 1.5)])
def test_trajectory_limits_must_lie_within_the_safety_limits(key, value):
    """The manager checks trajectories against control.trajectory, the loop against
    safety: wider trajectory limits would be accepted by one and refused by the other."""
    d = _data()
    d["control"]["trajectory"][key] = value
    with pytest.raises(ConfigError) as ei:
        from_mapping(d, Settings, source="sim.yaml")
    assert f"control.trajectory.{key} ({value:g} rad) must lie within" in str(ei.value)
    d["control"]["trajectory"][key] = d["safety"][key]  # equal is fine
    from_mapping(d, Settings, source="sim.yaml")


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["hal"]["sim"].update(priority=80), "hal.sim.priority (80) must be below "
                                                    "rt.priority (80)"),
    (lambda d: d["hal"]["sim"].update(frozen_twin_wait_s=0.25),
     "hal.sim.frozen_twin_wait_s (0.25 s) must be below loop.max_gap_s (0.25 s)"),
    (lambda d: d["hal"]["sim"].update(frozen_twin_after_s=0.02),
     "hal.sim.frozen_twin_after_s (0.02 s) must be below safety.stale_input_s (0.02 s)"),
])
def test_the_twin_process_stays_below_the_loop(edit, message):
    """Its FIFO priority below the loop's; a read waiting for it shorter than a gap."""
    d = _data()
    edit(d)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        from_mapping(d, Settings, source="sim.yaml")
    d["rt"]["priority"] = 0  # no FIFO loop: the twin's priority alone is fine
    d["hal"]["sim"]["frozen_twin_wait_s"] = 0.1
    d["hal"]["sim"]["frozen_twin_after_s"] = 0.005
    from_mapping(d, Settings, source="sim.yaml")
