"""``pam-rt daemon --config FILE [--socket PATH] [--state-dir DIR]``: the manager process."""

from __future__ import annotations

import argparse


def _run(args: argparse.Namespace) -> int:
    from pam_rt.daemon import run_from_args

    return run_from_args(args)


def register(sub) -> None:
    from pam_rt.daemon import add_arguments

    p = sub.add_parser("daemon", help="run the controller daemon (manager + control process)")
    add_arguments(p)
    p.set_defaults(func=_run)
