"""The cascade over host stalls: the twin in lockstep runs on with the last valve command
held (as the NI 9269 holds its output), the cascade skips those slots and is handed the
actual interval. Advancing every law by that interval keeps the tracking close to the
stall-free run; stepping by the nominal period after each stall does not."""

from __future__ import annotations

import numpy as np
import pytest

from pam_rt.calibration import SensorCalibration
from pam_rt.control.factory import build_cascade
from pam_rt.control.reference import Trajectory
from pam_rt.files.trajectory import load_trajectory
from pam_rt.hal.base import AI_ANGLE, AI_PRESSURE, N_AI
from pam_rt.hal.sim import SimHal
from pam_rt.settings.sim import SimSettings

T = 1e-3
#: (tick index, skipped slots) of the stalls: 100 ms each, on the climb, the dwell at
#: the top, and the descent of the short trajectory.
STALLS = {2600: 100, 3100: 100, 4500: 100, 5600: 100, 6000: 100}


def _run(plant, control, spec, time_true: bool, stalls: dict[int, int]):
    casc = build_cascade(plant, control, T)
    cal = SensorCalibration.from_params(plant.sensors)
    hal = SimHal(plant, SimSettings(clock="virtual", seed=1, initial_angle_rad=0.3), T)
    raw = np.zeros(N_AI)
    err = []
    om_err = []
    with hal:
        hal.read(raw)
        th, p = cal.angle_rad(float(raw[AI_ANGLE])), cal.pressure_bar(float(raw[AI_PRESSURE]))
        traj = Trajectory.build(spec, th)
        casc.reset(th, p)
        slot = 0
        dt = T
        while slot * T < traj.duration_s:
            r, rd, rdd = traj.sample(slot * T)
            hal.write(casc.step(r, rd, rdd, th, p, dt if time_true else T))
            err.append(abs(hal.twin.theta - r))
            om_err.append(abs(casc.omega_est - hal.twin.omega))
            skip = stalls.get(slot, 0)
            for _ in range(skip + 1):  # a stall: the twin runs on, the valve held
                hal.read(raw)
            slot += 1 + skip
            dt = (1 + skip) * T
            th = cal.angle_rad(float(raw[AI_ANGLE]))
            p = cal.pressure_bar(float(raw[AI_PRESSURE]))
    return max(err), max(om_err)


@pytest.mark.slow  # three 7 s runs in lockstep: about 10 s of CPU
def test_stalls_cost_little_when_the_laws_advance_by_the_actual_interval(
    plant, sim_settings, trajectories_dir
):
    spec = load_trajectory(trajectories_dir / "short.yaml", sim_settings.control.trajectory)
    ctl = sim_settings.control
    e0, w0 = _run(plant, ctl, spec, True, {})
    e1, w1 = _run(plant, ctl, spec, True, STALLS)
    e_nom, w_nom = _run(plant, ctl, spec, False, STALLS)
    print(f"no stalls {e0:.4f} rad {w0:.3f} rad/s; time-true {e1:.4f} {w1:.3f}; "
          f"nominal steps {e_nom:.4f} {w_nom:.3f}")
    # each stall holds the valve for 100 ms, and what the held command does is the same
    # whatever the laws do next: 0.0073 -> 0.0132 rad here (the earlier, slower design
    # tracked this run within 0.024 rad without stalls); stepping the laws by one period
    # after a stall doubles it (0.029)
    assert e1 < 0.02
    assert e1 < 0.6 * e_nom
    assert w1 < w_nom / 2  # the velocity estimate does not spike after a stall
