"""``pam-rt sim-run``: the whole cascade on the twin in lockstep, with the paper's metrics.

No daemon: SimHal's virtual clock advances the plant one period per tick, so the run
goes as fast as the CPU allows (``speed_factor`` = simulated s per wall s).
"""

from __future__ import annotations

import math
from pathlib import Path

from pam_rt.commands._common import (
    DEFAULT_SIM_CONFIG,
    CommandError,
    add_json_flag,
    console,
    emit,
    err_console,
)


def register(sub) -> None:
    p = sub.add_parser(
        "sim-run",
        help="run a trajectory through the full cascade on the twin (lockstep) and score it",
        description=(
            "Run the cascade (outer H-infinity or PID + feedforward + feedback-linearised "
            "pressure loop) on the digital twin in lockstep and report the paper's "
            "tracking metrics."
        ),
    )
    p.add_argument("--trajectory", default="paper", metavar="FILE|NAME",
                   help="trajectory YAML, or the name of a shipped one (default: paper)")
    p.add_argument(
        "--controller",
        metavar="FILE|NAME",
        help="controller YAML or the name of a shipped one (default: the configuration's, "
        "or its <design>_<rate>hz sibling at another --rate)",
    )
    p.add_argument("--outer", choices=("hinf", "pid"), help="outer loop (default: config)")
    p.add_argument(
        "--feedforward", choices=("none", "nominal", "scheduled"), help="(default: config)"
    )
    hy = p.add_mutually_exclusive_group()
    hy.add_argument(
        "--hysteresis",
        action="store_true",
        help="with --feedforward scheduled: also cancel the muscle's hysteresis "
        "(calibration/muscle.yaml Dahl element) along the reference (default: config)",
    )
    hy.add_argument("--no-hysteresis", action="store_true",
                    help="do not cancel the muscle's hysteresis (default: config)")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="loop rate, Hz (default: the configuration's loop.rate_hz)")
    p.add_argument("--score", choices=("true", "measured"), default="true",
                   help="score the twin's true angle and velocity (default), or the measured "
                   "angle and estimated velocity as the daemon's runs are scored; --json "
                   "reports both")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument(
        "--perturb",
        metavar="SPEC",
        help="twin deviations from calibration, e.g. force=1.2,friction=0.8,valve=1.2 "
        "(factors), leakage=1.5 (x valve leakage band), offset=-0.1 (valve null offset, V)",
    )
    p.add_argument(
        "--corners",
        type=float,
        nargs="?",
        const=0.2,
        metavar="FRACTION",
        help="also run the 8 corners of muscle force, friction and valve area scaled by "
        "1 +- FRACTION (default 0.2), and 2 valve corners (null offset +-0.1 V with "
        "leakage x1.5), and report the worst case",
    )
    p.add_argument(
        "--stalls",
        metavar="N:MS[:SEED]",
        help="inject N host stalls of MS ms at seeded random times (SEED: default --seed): "
        "the valve holds its last command, the loop skips the missed slots and the next "
        "tick advances by the whole interval",
    )
    p.add_argument("--initial-angle", type=float, metavar="RAD", help="joint start angle, rad")
    p.add_argument(
        "--config",
        default=str(DEFAULT_SIM_CONFIG),
        metavar="FILE",
        help="daemon configuration for the control settings and calibration (default: %(default)s)",
    )
    p.add_argument("--plot", metavar="FILE",
                   help="write the paper's Fig. 14-16 (.png, .pdf or .svg); with --corners "
                        "also the corner runs' envelope as FILE_corners.<ext>")
    p.add_argument("--save", metavar="FILE",
                   help="write the time series: .csv (metadata in NAME.json beside it), .npz "
                        "or .mat (with --corners: a struct per run in .mat, else a file per "
                        "corner NAME_corner_<i>.<ext>)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from pam_rt.analysis.metrics import METRIC_KEYS
    from pam_rt.analysis.runconfig import RunConfigError, control_for_rate, rate_name
    from pam_rt.analysis.simrun import RUN_KEYS, SCORES, parse_perturb, run_sim
    from pam_rt.analysis.stalls import parse_stalls
    from pam_rt.files.trajectory import load_trajectory
    from pam_rt.model.capability import JointCapability
    from pam_rt.model.params import load_plant
    from pam_rt.model.perturb import corner_set
    from pam_rt.packaged import named
    from pam_rt.settings import load_settings

    if args.rate is not None and not (math.isfinite(args.rate) and 10.0 <= args.rate <= 10000.0):
        raise CommandError(f"--rate must be between 10 and 10000 Hz, got {args.rate:g}")
    _check_output_names(args)
    try:
        perturb = parse_perturb(args.perturb)
        stalls = parse_stalls(args.stalls)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    cfg = load_settings(named(args.config, "config"))
    if args.rate is None:
        args.rate = cfg.loop.rate_hz
    try:
        ctl = control_for_rate(
            cfg.control, args.rate,
            controller=named(args.controller, "controller") if args.controller else None,
            outer=args.outer, feedforward=args.feedforward,
            hysteresis=True if args.hysteresis else (False if args.no_hysteresis else None),
        )
    except RunConfigError as exc:
        raise CommandError(str(exc)) from None
    plant = load_plant(cfg.calibration_dir)
    cap = JointCapability.from_plant(plant, ctl.pressure_max_bar)
    spec = load_trajectory(named(args.trajectory, "trajectory"), ctl, cap)
    start = args.initial_angle
    if start is None:
        sim = getattr(cfg.hal, "sim", None)
        start = getattr(sim, "initial_angle_rad", 0.0) if sim is not None else 0.0

    if args.corners is not None:
        if args.perturb:
            raise CommandError("--corners and --perturb exclude each other")
        if not (math.isfinite(args.corners) and 0.0 < args.corners < 1.0):
            raise CommandError(f"--corners fraction must be in (0, 1), got {args.corners:g}")
        f = args.corners
        perturbs = [perturb] + corner_set(f)
    else:
        perturbs = [perturb]

    human = not getattr(args, "json", False)
    common = dict(seed=args.seed, initial_angle_rad=start, capability=cap, stalls=stalls)
    results = []
    if human:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        prog = Progress(
            TextColumn("[bold]sim-run[/] {task.description}"),
            BarColumn(),
            TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
        )
        with prog:
            for i, pt in enumerate(perturbs):
                task = prog.add_task(f"{spec.name} [{i + 1}/{len(perturbs)}]", total=1.0)

                def progress(t: float, total: float, task=task) -> None:
                    prog.update(task, completed=t, total=total)

                try:
                    results.append(run_sim(spec, plant, ctl, args.rate, perturb=pt,
                                           progress=progress, **common))
                except ValueError as exc:  # stalls that do not fit the run
                    raise CommandError(str(exc)) from None
                prog.remove_task(task)
    else:
        for pt in perturbs:
            try:
                results.append(run_sim(spec, plant, ctl, args.rate, perturb=pt, **common))
            except ValueError as exc:
                raise CommandError(str(exc)) from None
    res = results[0]
    m = res.metrics(args.score)
    hy = " + hysteresis" if ctl.feedforward_hysteresis else ""
    title = (
        f"{spec.name}: {res.info['controller_name']}, feedforward {ctl.feedforward}{hy}, "
        f"{rate_name(args.rate)} Hz, {args.score} state"
    )
    figures, saved = _write_outputs(args, results, cfg, plant, title)
    data = {
        "trajectory": spec.name,
        # what time_scale: auto stretched (the metrics score the executed reference)
        "notes": list(res.traj.notes),
        **{k: res.info[k] for k in RUN_KEYS},
        "duration_s": res.duration_s,
        "wall_s": res.wall_s,
        "speed_factor": res.speed_factor,
        "cpu_s": res.info["cpu_s"],
        "speed_factor_cpu": res.speed_factor_cpu,
        "saturated_ticks": res.info["saturated_ticks"],
        "stalls": None if stalls is None else {
            "count": stalls.count, "duration_ms": stalls.duration_ms,
            "seed": stalls.seed if stalls.seed is not None else args.seed},
        "missed_slots": res.info["missed_slots"],
        "score": args.score,
        **{k: v for k, v in m.items() if k != "segments"},
        "segments": m["segments"],
        "plot": args.plot,
        # both scores side by side: the twin's truth and what the daemon would report
        "scores": {sc: _summary(res.metrics(sc) if sc != args.score else m) for sc in SCORES},
        "figures": figures,
        "saved": saved,
    }
    if len(results) > 1:
        corners = []
        for r in results[1:]:
            mc = r.metrics(args.score)
            corners.append(
                {"perturb": r.info["perturb"], **{k: mc[k] for k in METRIC_KEYS}}
            )
        data["corners"] = corners
        data["worst_corner"] = {
            k: max(_worst(c[k]) for c in corners) for k in METRIC_KEYS
        }
    emit(args, data, lambda: _render(data))
    return 0


def _summary(m: dict) -> dict:
    """The summary metrics (no per-segment detail)."""
    from pam_rt.analysis.metrics import METRIC_KEYS

    return {k: m[k] for k in (*METRIC_KEYS, "max_abs_error")}


def _check_output_names(args) -> None:
    """Refuse a --plot or --save name of an unknown kind before anything runs."""
    from pam_rt.analysis.export import format_of
    from pam_rt.analysis.figures import figure_format

    try:
        if args.plot:
            figure_format(args.plot)
        if args.save:
            format_of(args.save)
    except ValueError as exc:
        raise CommandError(str(exc)) from None


def _corners_path(plot: str) -> Path:
    p = Path(plot)
    return p.with_name(f"{p.stem}_corners{p.suffix}")


def _write_outputs(args, results, cfg, plant, title: str) -> tuple[list[str], list[str]]:
    """The figures (--plot; with corners also their envelope) and the saved time series
    (--save) of the runs; their paths."""
    from pam_rt.analysis.sim_views import sim_table

    figures: list[str] = []
    if args.plot:
        from pam_rt.analysis.figures import PlotUnavailable
        from pam_rt.analysis.plot import limits_from, plot_run
        from pam_rt.analysis.plot_corners import plot_corners
        from pam_rt.analysis.sim_views import sim_series

        lim = limits_from(cfg.safety, plant.valve)
        series = [sim_series(r, lim, title) for r in results]
        try:
            figures.append(str(plot_run(args.plot, series[0])))
            if len(results) > 1:
                note = (f"nominal and {len(results) - 1} plant corners: muscle force, "
                        f"friction and valve area each x (1 +- {args.corners:g}), and the "
                        "valve's null offset with a wider leakage band")
                figures.append(str(plot_corners(_corners_path(args.plot), series[0],
                                                series[1:], note, title)))
        except PlotUnavailable as exc:
            raise CommandError(str(exc)) from None
        except OSError as exc:
            raise CommandError(f"cannot write {args.plot}: {exc}") from None
    saved: list[str] = []
    if args.save:
        from pam_rt.analysis.export import write_tables

        tables = [sim_table(results[0], "run")]
        tables += [sim_table(r, f"corner_{i}") for i, r in enumerate(results[1:], start=1)]
        try:
            saved = [str(p) for p in write_tables(args.save, tables)]
        except OSError as exc:
            raise CommandError(f"cannot write {args.save}: {exc}") from None
    return figures, saved


def _worst(v) -> float:
    """Largest value of a metric (lists: their largest element), NaN-safe."""
    vals = v if isinstance(v, list) else [v]
    vals = [x for x in vals if not math.isnan(x)]
    return max(vals) if vals else math.nan


def _f(x: float, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _render(d: dict) -> None:
    from rich.table import Table

    head = (
        f"[bold]{d['trajectory']}[/]  controller [cyan]{d['controller_name']}[/]  feedforward "
        f"[cyan]{d['feedforward']}{' + hysteresis' if d['feedforward_hysteresis'] else ''}"
        f"[/]  {d['rate_hz']:g} Hz  seed {d['seed']}  scoring the {d['score']} state"
    )
    pert = d["perturb"]
    if any(v != (0.0 if k == "offset_V" else 1.0) for k, v in pert.items()):
        head += "  perturb " + ",".join(f"{k}={v:g}" for k, v in pert.items())
    console.print(head)
    for note in d["notes"]:
        console.print(f"[yellow]note[/] {note}")
    ss = Table(title="steady states", caption="mean |theta - r| / |r|, last half of the dwell")
    ss.add_column("#", justify="right")
    ss.add_column("angle [rad]", justify="right")
    ss.add_column("rel. error", justify="right")
    for i, (a, e) in enumerate(
        zip(d["steady_state_angles"], d["steady_state_rel_error"], strict=True), start=1
    ):
        style = "green" if e < 0.01 else ("yellow" if e < 0.02 else "red")
        ss.add_row(str(i), f"{a:.3f}", f"[{style}]{_f(100.0 * e, '.2f')} %[/]")
    console.print(ss)
    t = Table(title="transients")
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_row("max |error| climb", f"{_f(d['max_abs_error_climb'], '.4f')} rad")
    t.add_row("max |error| descent", f"{_f(d['max_abs_error_descent'], '.4f')} rad")
    va, vd = d["max_velocity_error_accel"], d["max_velocity_error_decel"]
    t.add_row("max |velocity error| accelerating", f"{_f(va, '.3f')} rad/s")
    t.add_row("max |velocity error| decelerating", f"{_f(vd, '.3f')} rad/s")
    t.add_row("max overshoot", f"{_f(d['max_overshoot'], '.4f')} rad")
    t.add_row("pressure demand saturated", f"{d['saturated_ticks']} ticks")
    if d["stalls"]:
        st = d["stalls"]
        t.add_row("host stalls", f"{st['count']} x {st['duration_ms']:g} ms "
                  f"({d['missed_slots']} slots missed)")
    t.add_row("simulated / wall", f"{d['duration_s']:.1f} s / {d['wall_s']:.2f} s")
    t.add_row(
        "speed factor",
        f"{d['speed_factor']:.1f} x real time ({d['speed_factor_cpu']:.1f} x per CPU s)",
    )
    console.print(t)
    if d.get("corners"):
        c = Table(title="plant corners (twin perturbed, controller unchanged)")
        for col in ("force", "friction", "valve", "leakage", "offset [V]", "max ss error",
                    "climb", "descent", "overshoot"):
            c.add_column(col, justify="right")
        # each corner reports the summary metrics, worst_corner holds their keys
        rows = [{"perturb": d["perturb"], **{k: d[k] for k in d["worst_corner"]}}] + d["corners"]
        for r in rows:
            pt = r["perturb"]
            c.add_row(
                f"{pt['force']:g}", f"{pt['friction']:g}", f"{pt['valve']:g}",
                f"{pt['leakage']:g}", f"{pt['offset_V']:g}",
                f"{_f(100.0 * _worst(r['steady_state_rel_error']), '.2f')} %",
                f"{_f(r['max_abs_error_climb'], '.4f')}",
                f"{_f(r['max_abs_error_descent'], '.4f')}",
                f"{_f(r['max_overshoot'], '.4f')}",
            )
        w = d["worst_corner"]
        c.add_row(
            "[bold]worst", "", "", "", "",
            f"[bold]{_f(100.0 * w['steady_state_rel_error'], '.2f')} %",
            f"[bold]{_f(w['max_abs_error_climb'], '.4f')}",
            f"[bold]{_f(w['max_abs_error_descent'], '.4f')}",
            f"[bold]{_f(w['max_overshoot'], '.4f')}",
        )
        console.print(c)
    for f in d.get("figures") or []:
        console.print(f"figure: {f}")
    for f in d.get("saved") or []:
        console.print(f"saved: {f}")
