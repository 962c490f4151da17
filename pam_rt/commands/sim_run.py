"""``pam-rt sim-run``: the whole cascade on the twin in lockstep, with the paper's metrics.

No daemon: SimHal's virtual clock advances the plant one period per tick, so the run
goes as fast as the CPU allows (``speed_factor`` = simulated s per wall s).
"""

from __future__ import annotations

import dataclasses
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

#: Default controller file for a rate (the design toolchain ships 1000 and 250 Hz).
DEFAULT_CONTROLLER = "config/controllers/paper_M8_{rate}hz.yaml"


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
    p.add_argument("--trajectory", required=True, metavar="FILE", help="trajectory YAML")
    p.add_argument(
        "--controller",
        metavar="FILE",
        help="controller YAML (default: config/controllers/paper_M8_<rate>hz.yaml)",
    )
    p.add_argument("--outer", choices=("hinf", "pid"), help="outer loop (default: config)")
    p.add_argument(
        "--feedforward", choices=("none", "nominal", "scheduled"), help="(default: config)"
    )
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="loop rate, Hz")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument(
        "--perturb",
        metavar="SPEC",
        help="twin deviations from calibration, e.g. force=1.2,friction=0.8,valve=1.2",
    )
    p.add_argument("--initial-angle", type=float, metavar="RAD", help="joint start angle, rad")
    p.add_argument(
        "--config",
        default=str(DEFAULT_SIM_CONFIG),
        metavar="FILE",
        help="daemon configuration for the control settings and calibration (default: %(default)s)",
    )
    p.add_argument("--plot", metavar="FILE", help="write the paper's Fig. 14-16 as a PNG")
    add_json_flag(p)
    p.set_defaults(func=run)


def _rate_name(rate: float) -> str:
    return str(int(rate)) if float(rate).is_integer() else f"{rate:g}"


def run(args) -> int:
    from pam_rt.control.cascade import resolve_path
    from pam_rt.control.simrun import parse_perturb, run_sim
    from pam_rt.control.trajectory import load_trajectory
    from pam_rt.settings import load_settings
    from pam_rt.twin.params import load_plant

    if not (math.isfinite(args.rate) and 10.0 <= args.rate <= 10000.0):
        raise CommandError(f"--rate must be between 10 and 10000 Hz, got {args.rate:g}")
    try:
        perturb = parse_perturb(args.perturb)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    cfg = load_settings(args.config)
    ctl = cfg.control
    changes: dict = {}
    if args.outer:
        changes["outer"] = args.outer
    if args.feedforward:
        changes["feedforward"] = args.feedforward
    controller = args.controller or DEFAULT_CONTROLLER.format(rate=_rate_name(args.rate))
    changes["controller"] = str(resolve_path(controller))
    ctl = dataclasses.replace(ctl, **changes)
    if ctl.outer == "hinf" and not Path(ctl.controller).is_file():
        raise CommandError(
            f"controller file not found: {controller} (give --controller, or design one "
            f"with pam-rt synth --rate {_rate_name(args.rate)})"
        )
    spec = load_trajectory(args.trajectory, ctl.trajectory)
    plant = load_plant(cfg.calibration_dir)
    start = args.initial_angle
    if start is None:
        sim = getattr(cfg.hal, "sim", None)
        start = getattr(sim, "initial_angle_rad", 0.0) if sim is not None else 0.0

    human = not getattr(args, "json", False)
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
            task = prog.add_task(spec.name, total=1.0)

            def progress(t: float, total: float) -> None:
                prog.update(task, completed=t, total=total)

            res = run_sim(
                spec, plant, ctl, args.rate, seed=args.seed, perturb=perturb,
                initial_angle_rad=start, progress=progress,
            )
    else:
        res = run_sim(
            spec, plant, ctl, args.rate, seed=args.seed, perturb=perturb,
            initial_angle_rad=start,
        )
    m = res.metrics()
    if args.plot:
        from pam_rt.control.plot import PlotUnavailable, plot_run

        title = (
            f"{spec.name}: outer {ctl.outer}, feedforward {ctl.feedforward}, "
            f"{_rate_name(args.rate)} Hz"
        )
        try:
            plot_run(
                args.plot, res.t, res.r, res.rd, res.theta, res.omega, res.p_demand,
                res.p_meas, res.u, title=title,
            )
        except PlotUnavailable as exc:
            raise CommandError(str(exc)) from None
    data = {
        "trajectory": spec.name,
        "outer": ctl.outer,
        "feedforward": ctl.feedforward,
        "controller": ctl.controller if ctl.outer == "hinf" else None,
        "rate_hz": args.rate,
        "seed": args.seed,
        "perturb": res.info["perturb"],
        "duration_s": res.duration_s,
        "wall_s": res.wall_s,
        "speed_factor": res.speed_factor,
        "cpu_s": res.info["cpu_s"],
        "speed_factor_cpu": res.speed_factor_cpu,
        "saturated_ticks": res.info["saturated_ticks"],
        **{k: v for k, v in m.items() if k != "segments"},
        "segments": m["segments"],
        "plot": args.plot,
    }
    emit(args, data, lambda: _render(data))
    return 0


def _f(x: float, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _render(d: dict) -> None:
    from rich.table import Table

    head = (
        f"[bold]{d['trajectory']}[/]  outer [cyan]{d['outer']}[/]  feedforward "
        f"[cyan]{d['feedforward']}[/]  {d['rate_hz']:g} Hz  seed {d['seed']}"
    )
    pert = d["perturb"]
    if any(v != 1.0 for v in pert.values()):
        head += "  perturb " + ",".join(f"{k}={v:g}" for k, v in pert.items())
    console.print(head)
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
    t.add_row("simulated / wall", f"{d['duration_s']:.1f} s / {d['wall_s']:.2f} s")
    t.add_row(
        "speed factor",
        f"{d['speed_factor']:.1f} x real time ({d['speed_factor_cpu']:.1f} x per CPU s)",
    )
    console.print(t)
    if d.get("plot"):
        console.print(f"plot: {d['plot']}")
