"""Arguments shared by the design commands (synth, robustness)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from pam_rt.commands._common import CALIBRATION_DIR

DEFAULT_MODEL_SET = CALIBRATION_DIR / "model_set.yaml"


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def add_model_set(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--model-set",
        type=Path,
        default=DEFAULT_MODEL_SET,
        metavar="FILE",
        help="model-set YAML (default: calibration/model_set.yaml)",
    )
    p.add_argument(
        "--midrange",
        action="store_true",
        help="use the midrange of the models as nominal even if the set states its own",
    )


def add_w1(p: argparse.ArgumentParser, *, default_M: float | None = 8.0) -> None:
    p.add_argument("--M", type=finite_float, default=default_M,
                   help="W1 high-frequency gain is 1/M (default 8)")
    p.add_argument("--w0", type=finite_float, default=3.0,
                   help="W1 numerator constant, rad/s (default 3)")
    p.add_argument("--A", type=finite_float, default=0.0,
                   help="W1 pole at -A, rad/s; 0 = integrator (default 0)")
    p.add_argument("--factor", type=finite_float, default=1.1,
                   help="gamma = factor * gamma_min (default 1.1)")
