"""What every subcommand shares: --json output, error reporting, paths."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console

from pam_rt import REPO_ROOT
from pam_rt.config import ConfigError
from pam_rt.hal.base import HalError

#: Console for humans (tables, live views); errors go to stderr.
console = Console()
err_console = Console(stderr=True)

#: Default locations inside a checkout.
CONFIG_DIR = REPO_ROOT / "config"
CALIBRATION_DIR = REPO_ROOT / "calibration"
DEFAULT_SIM_CONFIG = CONFIG_DIR / "sim.yaml"


class CommandError(Exception):
    """A user-facing failure: printed as one line, exit code ``code`` (default 1)."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def emit(args: argparse.Namespace, data: Any, render: Callable[[], None] | None = None) -> None:
    """Print ``data`` as JSON when ``--json`` was given, else call ``render()``."""
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps(_jsonable(data), indent=2) + "\n")
        sys.stdout.flush()
    elif render is not None:
        render()


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.func`` and turn known errors into one clear line and an exit code."""
    try:
        rc = args.func(args)
        return 0 if rc is None else int(rc)
    except CommandError as exc:
        _fail(args, str(exc))
        return exc.code
    except (ConfigError, HalError) as exc:
        _fail(args, str(exc))
        return 1
    except KeyboardInterrupt:
        _fail(args, "interrupted")
        return 130


def _fail(args: argparse.Namespace, message: str) -> None:
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps({"error": message}) + "\n")
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
