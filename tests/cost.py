"""``--cost=N``: the N tests that cost the most CPU, with their wall time.

A test's CPU is the test process's own (``time.process_time``) plus that of every child
process it reaped (``RUSAGE_CHILDREN``: a daemon's CPU includes its control process's, once
the daemon has reaped it). Measured from the start of set-up to the end of tear-down, so a
module- or session-scoped fixture is charged to the test that sets it up or tears it down.
Works with pytest-xdist: each worker measures, the controller prints.
"""

from __future__ import annotations

import resource
import time

import pytest

_KEY = "cost"


def pytest_addoption(parser):
    parser.addoption("--cost", type=int, default=0, metavar="N",
                     help="list the N tests costing the most CPU (own + reaped children), "
                          "with their wall time")


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_setup(item):
    if item.config.getoption("--cost"):
        item._cost_start = (time.perf_counter(), time.process_time(), _children_cpu_s())
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    start = getattr(item, "_cost_start", None)
    if call.when != "teardown" or start is None:
        return
    wall0, own0, children0 = start
    outcome.get_result().user_properties.append(
        (_KEY, (time.perf_counter() - wall0, time.process_time() - own0,
                _children_cpu_s() - children0)))


class _Collector:
    def __init__(self, n: int):
        self.n = n
        self.rows: list[tuple[float, float, float, str]] = []

    def pytest_runtest_logreport(self, report):
        for key, value in report.user_properties:
            if key == _KEY and report.when == "teardown":
                wall, own, children = value
                self.rows.append((own + children, own, wall, report.nodeid))

    def pytest_terminal_summary(self, terminalreporter):
        rows = sorted(self.rows, reverse=True)
        total_cpu = sum(r[0] for r in rows)
        total_wall = sum(r[2] for r in rows)
        tr = terminalreporter
        tr.section(f"cost: top {self.n} by CPU (own + children), s")
        tr.write_line(f"{'cpu':>7} {'own':>7} {'wall':>7}  test")
        for cpu, own, wall, nodeid in rows[:self.n]:
            tr.write_line(f"{cpu:7.2f} {own:7.2f} {wall:7.2f}  {nodeid}")
        tr.write_line(f"{total_cpu:7.2f} {'':>7} {total_wall:7.2f}  total of {len(rows)} "
                      f"tests (wall summed over workers)")


def pytest_configure(config):
    n = config.getoption("--cost")
    if n and not hasattr(config, "workerinput"):  # the controller (or a run without xdist)
        config.pluginmanager.register(_Collector(n), "cost-collector")
