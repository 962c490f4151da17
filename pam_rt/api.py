"""The Python API: pam_rt from a script or a notebook, one import.

::

    from pam_rt import api

    res = api.simulate("paper")                 # the paper's experiment on the twin
    print(res.metrics["steady_state_rel_error"])
    res["theta_true_rad"], res["t_s"]           # arrays, JSON-style names (unit in the name)
    res.plot("paper.png"); res.save("paper.mat")

    run = api.load_run("/var/lib/pam-rt", "last")   # a run the daemon recorded
    run["theta_meas_rad"], run.header["trajectory"]["name"]

    design = api.synthesize(M=8, w0=3, A=0, rate_hz=250, out="mine_250hz.yaml")
    K = api.to_statespace("mine_250hz.yaml")     # control.StateSpace, named signals

Names of arrays (and of the columns of :meth:`Result.save`) follow the JSON style of the
command line: the unit in the name, the twin's true state told apart from what the
controller measured (``theta_true_rad`` / ``theta_meas_rad``). Angles rad, pressures
bar gauge, voltages V, times s.

Everything here is a thin layer over the modules the commands use
(:mod:`pam_rt.analysis.simrun`, :mod:`pam_rt.runtime.recorder`, :mod:`pam_rt.design`);
errors are theirs (ConfigError for a bad file, ValueError for a bad argument,
LookupError for a missing run).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_config", "simulate", "Result", "load_run", "Run", "synthesize",
           "to_statespace"]

#: The named perturbations :func:`simulate` accepts (factors on the twin's calibration).
PERTURB_NAMES = {"force": "force_scale", "friction": "friction_scale",
                 "valve": "valve_area_scale"}


def load_config(path: str | Path | None = None):
    """The daemon configuration (:class:`pam_rt.settings.Settings`) of ``path``; default
    the shipped twin configuration ``config/sim.yaml``."""
    from pam_rt.packaged import config_dir
    from pam_rt.settings import load_settings

    return load_settings(path if path is not None else config_dir() / "sim.yaml")


class _Arrays:
    """Item access to ``arrays`` by name; ``names`` lists them."""

    arrays: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.arrays[name]
        except KeyError:
            raise KeyError(f"no array {name!r}; have {', '.join(self.arrays)}") from None

    @property
    def names(self) -> list[str]:
        return list(self.arrays)


@dataclass
class Result(_Arrays):
    """One simulated run: ``arrays`` (name -> 1-D array, see the module docstring),
    ``metrics`` (the paper's tracking metrics), ``info`` (what was run: controller, outer
    loop, feedforward, rate, seed, perturbation, timing) and ``sim`` (the underlying
    :class:`~pam_rt.analysis.simrun.SimRunResult`)."""

    arrays: dict[str, np.ndarray]
    metrics: dict[str, Any]
    info: dict[str, Any]
    sim: Any = field(repr=False)
    limits: Any = field(default=None, repr=False)

    def save(self, path: str | Path) -> list[Path]:
        """Write the run as .csv (+ NAME.json), .npz or .mat by the extension; the files."""
        from pam_rt.analysis.export import write_tables
        from pam_rt.analysis.sim_views import sim_table

        return write_tables(path, [sim_table(self.sim)])

    def plot(self, path: str | Path, title: str | None = None) -> Path:
        """The run figure (.png, .pdf or .svg by the extension); its path."""
        from pam_rt.analysis.plot import plot_run
        from pam_rt.analysis.sim_views import sim_series

        name = title if title is not None else self.sim.traj.name
        return plot_run(path, sim_series(self.sim, self.limits, name))


def _perturb(p):
    from pam_rt.analysis.simrun import parse_perturb
    from pam_rt.model.perturb import Perturb

    if p is None or isinstance(p, Perturb):
        return p if p is not None else Perturb()
    if isinstance(p, str):
        return parse_perturb(p)
    if isinstance(p, Mapping):
        bad = set(p) - set(PERTURB_NAMES)
        if bad:
            raise ValueError(f"perturb: unknown {', '.join(sorted(bad))} "
                             f"(known: {', '.join(PERTURB_NAMES)})")
        return parse_perturb(",".join(f"{k}={float(v)!r}" for k, v in p.items()))
    raise TypeError(f"perturb: a mapping, a 'force=1.2,...' text or a Perturb, not {p!r}")


def simulate(trajectory="paper", *, config: str | Path | None = None,
             controller: str | Path | None = None, outer: str | None = None,
             feedforward: str | None = None, rate_hz: float | None = None, seed: int = 0,
             perturb=None, initial_angle_rad: float | None = None) -> Result:
    """Run a trajectory through the full cascade on the twin, in lockstep (no daemon).

    ``trajectory``: a file, the name of a shipped one (``"paper"``) or a
    :class:`~pam_rt.files.trajectory.TrajectorySpec`. ``config`` (default the shipped
    twin configuration) gives the control settings, calibration and limits; ``controller``
    (a file or shipped name), ``outer`` (``"hinf"``/``"pid"``), ``feedforward``
    (``"none"``/``"nominal"``/``"scheduled"``) and ``rate_hz`` override it. ``perturb``
    scales the twin: ``{"force": 1.2, "friction": 0.8, "valve": 1.2}``. The start angle
    defaults to the configuration's twin start angle."""
    from pam_rt.analysis.plot import limits_from
    from pam_rt.analysis.runconfig import feedforward_changes
    from pam_rt.analysis.sim_views import SIM_COLUMNS
    from pam_rt.analysis.simrun import run_sim
    from pam_rt.control.factory import resolve_path
    from pam_rt.files.trajectory import TrajectorySpec, load_trajectory
    from pam_rt.model.params import load_plant
    from pam_rt.packaged import named

    cfg = load_config(config)
    changes: dict[str, Any] = {}
    if outer is not None:
        changes["outer"] = outer
    changes.update(feedforward_changes(feedforward, None))
    if controller is not None:
        changes["controller"] = str(resolve_path(named(controller, "controller")))
    ctl = dataclasses.replace(cfg.control, **changes)
    spec = trajectory if isinstance(trajectory, TrajectorySpec) else \
        load_trajectory(named(trajectory, "trajectory"), ctl.trajectory)
    plant = load_plant(cfg.calibration_dir)
    if initial_angle_rad is None:
        sim = getattr(cfg.hal, "sim", None)
        initial_angle_rad = getattr(sim, "initial_angle_rad", 0.0) if sim is not None else 0.0
    rate = float(rate_hz) if rate_hz is not None else cfg.loop.rate_hz
    res = run_sim(spec, plant, ctl, rate, seed=seed, perturb=_perturb(perturb),
                  initial_angle_rad=initial_angle_rad)
    arrays = {k: np.asarray(getattr(res, a)) for k, (a, _) in SIM_COLUMNS.items()}
    info = {**res.info, "trajectory": spec.name, "duration_s": res.duration_s,
            "wall_s": res.wall_s}
    return Result(arrays, res.metrics(), info, res, limits_from(cfg.safety, plant.valve))


@dataclass
class Run(_Arrays):
    """A recorded run: ``id``, ``header`` (its header.json), ``arrays`` (name -> array in
    the export's names, e.g. ``theta_meas_rad``, ``x`` the controller states N x k) and
    ``records`` (the raw telemetry records)."""

    id: str
    header: dict[str, Any]
    arrays: dict[str, np.ndarray]
    records: np.ndarray = field(repr=False)
    state_dir: Path = field(repr=False, default=Path("."))

    def save(self, path: str | Path) -> Path:
        """Export as .csv (+ NAME.json), .npz or .mat by the extension; the path."""
        from pam_rt.runtime.recorder import export_run

        return export_run(self.state_dir, self.id, None, path)

    def plot(self, path: str | Path) -> Path:
        """The run figure (.png, .pdf or .svg by the extension); its path."""
        from pam_rt.analysis.plot import plot_run
        from pam_rt.runtime.run_views import run_series

        return plot_run(path, run_series(self.header, self.records, title=self.id))


_LAST = re.compile(r"^last(?:~(\d+))?$")


def load_run(state_dir: str | Path, run: str | int = "last") -> Run:
    """A run recorded in ``state_dir``: its id, ``"last"``, ``"last~N"`` (N runs before
    the last) or an index into the runs oldest first (negative from the newest).
    LookupError if there is no such run."""
    from pam_rt.runtime import recorder
    from pam_rt.runtime.run_views import run_table

    rid = run
    m = _LAST.match(run) if isinstance(run, str) else None
    if m or isinstance(run, int):
        ids = [r["id"] for r in recorder.list_runs(state_dir)]
        k = -1 - int(m.group(1) or 0) if m else int(run)
        try:
            rid = ids[k]
        except IndexError:
            raise recorder.RunNotFound(
                f"no run {run!r} in {recorder.runs_dir(state_dir)} ({len(ids)} runs)") from None
    header, records = recorder.load_run(state_dir, rid)
    table = run_table(header, records)
    return Run(rid, header, dict(table.columns), records, Path(state_dir))


def synthesize(model_set: str | Path | None = None, *, M: float = 8.0, w0: float = 3.0,
               A: float = 0.0, rate_hz: float = 1000.0, factor: float | None = None,
               out: str | Path | None = None, name: str | None = None):
    """The H-infinity loop-shaping design (:class:`pam_rt.design.synth.Design`) for
    W1 = ((1/M) s + w0)/(s + A) on ``model_set`` (default the shipped
    ``calibration/model_set.yaml``), discretised at ``rate_hz``. With ``out`` the
    controller YAML is written too (what ``pam-rt synth`` writes; never over a file)."""
    from pam_rt.design import export, lsdp, uncertainty
    from pam_rt.design.synth import synthesise
    from pam_rt.packaged import calibration_dir

    ms = Path(model_set) if model_set is not None else calibration_dir() / "model_set.yaml"
    um = uncertainty.uncertain_model(uncertainty.load(ms), use_stated_nominal=True)
    design = synthesise(um, lsdp.W1(M, w0, A), rate_hz,
                        factor if factor is not None else lsdp.DEFAULT_FACTOR)
    if out is not None:
        out = Path(out)
        if out.exists():
            raise FileExistsError(f"{out} exists; not overwritten")
        cf = export.build_controller_file(
            design, name=name or out.stem, model_set_path=ms,
            generated_by=f"pam_rt.api.synthesize(M={M:g}, w0={w0:g}, A={A:g}, "
                         f"rate_hz={rate_hz:g})")
        export.write_controller(cf, out)
    return design


#: Signal names of the controller K (u = K (y - r): the angle error in, the pressure
#: demand out) and its states (Ks states, then the W1 integrator).
K_INPUT = "angle_error_rad"
K_OUTPUT = "p_demand_bar"


def to_statespace(file: str | Path, *, discrete: bool = False, which: str = "K"):
    """A controller file (or the name of a shipped one) as a ``control.StateSpace`` with
    named signals: input ``angle_error_rad`` (theta - r), output ``p_demand_bar``
    (positive feedback, u = K (y - r)), states ``ks_0`` .. and ``w1`` (``which="K"``).
    ``discrete=True``: the realisation the loop runs at its sample time."""
    import control

    from pam_rt.design.export import to_statespace as _to_ss
    from pam_rt.packaged import named

    K = _to_ss(named(file, "controller"), discrete=discrete, which=which)
    n = K.nstates
    states = [f"ks_{i}" for i in range(n - 1)] + ["w1"] if which == "K" else \
        [f"ks_{i}" for i in range(n)]
    return control.StateSpace(K.A, K.B, K.C, K.D, K.dt, inputs=[K_INPUT], outputs=[K_OUTPUT],
                              states=states, name=Path(str(file)).stem)
