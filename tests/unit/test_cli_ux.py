"""What a user sees of the client commands, without a daemon: the progress of a run that
faults, the wording of command replies, runs by handle and their listing in 80 columns,
one-line JSON, the daemon's log file, and --help that reads like a manual page."""

from __future__ import annotations

import argparse
import json
import re

import pytest
from rich.console import Console

from pam_rt import cli
from pam_rt.commands import control_cmds, logs, runs
from pam_rt.commands._common import CommandError
from pam_rt.manager.journal import LOG_FILE_NAME, Journal
from tests.helpers import write_runs


class _FakeClient:
    """Answers ``status`` from a script of answers (the last one repeats)."""

    def __init__(self, answers):
        self.answers = list(answers)

    def request(self, cmd, **kw):
        assert cmd == "status"
        return self.answers.pop(0) if len(self.answers) > 1 else self.answers[0]


def _record(monkeypatch, width=100) -> Console:
    c = Console(width=width, record=True, color_system=None, force_terminal=True)
    monkeypatch.setattr(control_cmds, "console", c)
    monkeypatch.setattr(runs, "console", c)
    monkeypatch.setattr(control_cmds, "WAIT_POLL_S", 0.0)
    return c


def test_the_progress_bar_of_a_faulted_run_stops_at_the_fault(monkeypatch):
    c = _record(monkeypatch)
    tracking = [{"state": "TRACKING", "traj_elapsed_s": t, "theta_meas_rad": 0.3,
                 "last_run": None} for t in (1.0, 2.5, 4.0)]
    fault = {"state": "FAULT", "fault": "TRACKING_ERROR", "traj_elapsed_s": 0.0,
             "last_run": None}
    end = {"state": "FAULT", "last_run": {"id": "r1", "end_state": "FAULT",
                                          "fault": "TRACKING_ERROR",
                                          "fault_reason": "|r - theta| > 0.2 rad",
                                          "n_ticks": 4000}}
    final = control_cmds.wait_for_run(_FakeClient([*tracking, fault, end]),
                                      {"run_id": "r1", "duration_s": 7.5})
    control_cmds._print_end("r1", final)
    out = c.export_text()
    assert "4.0/7.5 s" in out and "7.5/7.5 s" not in out
    assert "TRACKING_ERROR: |r - theta| > 0.2 rad" in out


def test_a_run_that_ends_fills_the_bar(monkeypatch):
    c = _record(monkeypatch)
    end = {"state": "HOLD", "last_run": {"id": "r1", "end_state": "HOLD", "fault": None}}
    control_cmds.wait_for_run(_FakeClient([end]), {"run_id": "r1", "duration_s": 7.5})
    assert "7.5/7.5 s" in c.export_text()


@pytest.mark.parametrize("reply, words", [
    ({"verb": "stop", "state_before": "TRACKING", "state": "STOPPING", "changed": True,
      "target_rad": 0.0}, "stopping (TRACKING -> STOPPING): ramping down to 0.000 rad"),
    ({"verb": "stop", "state_before": "IDLE", "state": "IDLE", "changed": False},
     "nothing to stop: the daemon is IDLE"),
    ({"verb": "hold", "state_before": "IDLE", "state": "HOLD", "changed": True,
      "target_rad": 0.7}, "holding at 0.700 rad (IDLE -> HOLD)"),
    ({"verb": "reset", "state_before": "HOLD", "state": "HOLD", "changed": False},
     "no fault to reset: the daemon is HOLD"),
    ({"verb": "abort", "state_before": "HOLD", "state": "IDLE", "changed": True},
     "aborted (HOLD -> IDLE)"),
])
def test_command_replies_are_worded_from_their_fields(reply, words):
    # the loop's own text is not what the user reads
    assert words in control_cmds.describe_reply({**reply, "message": "xyz"})


def _runs(n: int) -> list[dict]:
    return [{"id": f"20261215-0705{i:02d}-a-long-trajectory-name-of-forty-characters",
             "n_ticks": 100, "duration_s": 0.1, "trajectory": "paper", "start_time":
             "2026-12-15T07:05:00Z", "end_state": "HOLD", "fault": None, "complete": True,
             "lost_ticks": 0, "missed_slots": 7, "largest_gap_s": 0.0123} for i in range(n)]


def test_run_handles(tmp_path):
    rs = _runs(3)
    ids = [r["id"] for r in rs]
    assert runs.resolve_run(tmp_path, "last", rs) == ids[2]
    assert runs.resolve_run(tmp_path, "last~0", rs) == ids[2]
    assert runs.resolve_run(tmp_path, "last~2", rs) == ids[0]
    assert runs.resolve_run(tmp_path, "1", rs) == ids[0]
    assert runs.resolve_run(tmp_path, "3", rs) == ids[2]
    assert runs.resolve_run(tmp_path, "some-id", rs) == "some-id"
    with pytest.raises(CommandError, match="only 3 runs"):
        runs.resolve_run(tmp_path, "last~3", rs)
    with pytest.raises(CommandError, match=r"numbered 1\.\.3"):
        runs.resolve_run(tmp_path, "4", rs)
    with pytest.raises(CommandError, match="no runs"):
        runs.resolve_run(tmp_path, "last", [])


def test_runs_in_80_columns_show_every_id_whole(monkeypatch, tmp_path):
    c = _record(monkeypatch, width=80)
    rs = _runs(3)
    runs.render_runs(tmp_path, rs)
    out = c.export_text()
    lines = out.splitlines()
    for r in rs:  # each id whole, on a line of its own with its number
        assert any(ln.split()[1:] == [r["id"]] for ln in lines if ln.strip()), out
    assert "missed slots 7" in out and "largest gap 12.3 ms" in out
    assert "(`last` is #3)" in out


@pytest.fixture
def state_dir(tmp_path):
    return write_runs(tmp_path, ["20261215-070500-a", "20261215-070600-b"])


def test_runs_without_a_daemon_read_the_configured_state_dir(capsys, state_dir, tmp_path):
    cfg = tmp_path / "c.yaml"
    from tests.helpers import required_config_yaml

    cfg.write_text(required_config_yaml() + f"daemon:\n  state_dir: {state_dir}\n")
    # no daemon on that socket: the configuration says where the runs are
    assert cli.main(["runs", "--config", str(cfg), "--socket", str(tmp_path / "no.sock"),
                     "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in out["runs"]] == ["20261215-070500-a", "20261215-070600-b"]


def test_runs_without_a_daemon_or_a_config_fall_back_to_the_default(capsys, monkeypatch,
                                                                    state_dir, tmp_path):
    monkeypatch.setattr(runs, "INSTALLED_CONFIG", tmp_path / "absent.yaml")
    monkeypatch.setenv("STATE_DIRECTORY", str(state_dir))
    assert cli.main(["runs", "--socket", str(tmp_path / "no.sock"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["state_dir"] == str(state_dir)


def test_json_output_is_one_object_on_one_line(capsys, state_dir):
    assert cli.main(["runs", "--state-dir", str(state_dir), "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and isinstance(json.loads(out), dict)


def test_the_daemon_log_file_and_logs(capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.delenv("PAM_RT_DEBUG", raising=False)
    j = Journal()
    j.open_file(tmp_path)
    for i in range(15):
        j(6, f"line {i}")
    j(7, "client uid 1000 connected")  # debug: not written without PAM_RT_DEBUG
    j.close()
    assert logs.LOG_FILE_NAME == LOG_FILE_NAME
    text = (tmp_path / LOG_FILE_NAME).read_text()
    assert "line 14" in text and "connected" not in text
    capsys.readouterr()
    assert cli.main(["logs", "-n", "3", "--state-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln.split("] ", 1)[1] for ln in out] == ["line 12", "line 13", "line 14"]


def test_logs_under_systemd_run_journalctl(monkeypatch):
    assert logs.journalctl_argv(20, True) == ["journalctl", "-u", "pam-rt.service", "-n",
                                              "20", "--no-pager", "-f"]


# --------------------------------------------------------------------------- --help

#: Sphinx/RST markup, test notes and floats printed with more digits than they mean.
_MARKUP = re.compile(r"``|:(class|func|mod|meth|data|attr):|\(tests?\b|for tests|"
                     r"\b\d+\.\d{4,}\b")


def _parsers(parser: argparse.ArgumentParser, path=("pam-rt",)):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def test_every_help_reads_like_a_manual_page():
    bad = []
    for path, p in _parsers(cli.build_parser()):
        text = p.format_help()
        for m in _MARKUP.finditer(text):
            where = text[max(0, m.start() - 40):m.end() + 20]
            bad.append(f"{' '.join(path)}: {m.group(0)!r} in ...{where!r}")
    assert not bad, "\n".join(bad)


# --------------------------------------------------------------------------- Ctrl-C


def test_ctrl_c_in_plot_is_one_line_and_exit_130(capsys, monkeypatch, state_dir):
    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(runs, "plot_recorded_run", interrupted)
    assert cli.main(["plot", "last", "--state-dir", str(state_dir), "--json"]) == 130
    out = capsys.readouterr()
    assert out.out == ""  # nothing on stdout: a JSON reader sees no half answer
    assert out.err.strip() == "interrupted"


def test_ctrl_c_while_the_commands_load_is_one_line(capsys, monkeypatch):
    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["status"]) == 130
    assert capsys.readouterr().err == "interrupted\n"
