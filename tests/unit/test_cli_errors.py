"""Bad input and a bad environment give the CLI one line on stderr naming the problem,
a non-zero exit code and never a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pam_rt import cli
from pam_rt.runtime import recorder as rec
from tests.helpers import write_runs
from tests.paths import REPO_ROOT

SIM = str(REPO_ROOT / "config" / "sim.yaml")


def _one_line_error(capsys, argv, *expect):
    rc = cli.main(argv)
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert rc != 0, out
    assert "Traceback" not in out.err + out.out
    assert len(lines) == 1, out.err
    for e in expect:
        assert e in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def files(tmp_path):
    (tmp_path / "latin1.yaml").write_bytes(b"name: caf\xe9\n")
    (tmp_path / "utf16.yaml").write_text("name: x\n", encoding="utf-16")
    (tmp_path / "nul.yaml").write_bytes(b"name: x\x00\n")
    (tmp_path / "afile").write_text("x")
    return tmp_path


@pytest.mark.parametrize("name, expect", [
    ("latin1.yaml", "not UTF-8 text"),
    ("utf16.yaml", "UTF-16"),
    ("nul.yaml", "NUL"),
    ("missing.yaml", "no such trajectory file"),
    (".", "is a directory"),
])
def test_start_with_a_bad_trajectory_file(capsys, files, name, expect):
    # the file is read before any connection: no daemon is needed to see the error
    _one_line_error(capsys, ["start", str(files / name), "--socket", str(files / "s.sock")],
                    expect)


def test_start_refuses_a_device(capsys, tmp_path):
    _one_line_error(capsys, ["start", "/dev/zero", "--socket", str(tmp_path / "s")],
                    "/dev/zero", "not a regular file")


@pytest.mark.parametrize("cmd", [["status"], ["stop"], ["runs"], ["start", SIM]])
def test_socket_path_too_long(capsys, cmd):
    long = "/tmp/" + "s" * 120
    _one_line_error(capsys, [*cmd, "--socket", long], "socket path", "107")


def test_no_daemon_is_one_line(capsys, tmp_path):
    _one_line_error(capsys, ["status", "--socket", str(tmp_path / "none.sock")], "NOT_RUNNING")


@pytest.mark.parametrize("cmd", [["runs"], ["export", "last"], ["plot", "last"]])
def test_state_dir_that_is_a_file(capsys, files, cmd):
    _one_line_error(capsys, [*cmd, "--state-dir", str(files / "afile")], "afile",
                    "not a directory")


def test_daemon_state_dir_that_is_a_file(capsys, files):
    _one_line_error(capsys, ["daemon", "--config", SIM, "--state-dir", str(files / "afile"),
                             "--socket", str(files / "d.sock")], "afile", "not a directory")


@pytest.fixture
def corrupt_run(tmp_path):
    write_runs(tmp_path, ["a-good", "b-bad"])
    (rec.runs_dir(tmp_path) / "b-bad" / rec.HEADER_NAME).write_text('{"dtype": [["tick"')
    return tmp_path


def test_runs_lists_a_corrupt_header_as_corrupt(capsys, corrupt_run):
    import json

    assert cli.main(["runs", "--state-dir", str(corrupt_run), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    by_id = {r["id"]: r for r in out["runs"]}
    assert by_id["a-good"]["complete"] is True and "corrupt" not in by_id["a-good"]
    assert "header.json" in by_id["b-bad"]["corrupt"] and by_id["b-bad"]["complete"] is False


@pytest.mark.parametrize("cmd", [["export", "b-bad"], ["export", "last"], ["plot", "b-bad"],
                                 ["export", "b-bad", "--format", "mat"]])
def test_export_and_plot_of_a_corrupt_run(capsys, corrupt_run, cmd):
    _one_line_error(capsys, [*cmd, "--state-dir", str(corrupt_run)], "header.json",
                    "not a run header")


def test_export_to_a_directory_is_one_line(capsys, corrupt_run, tmp_path):
    _one_line_error(capsys, ["export", "a-good", "--state-dir", str(corrupt_run), "--out",
                             str(tmp_path)], str(tmp_path))


def test_as_a_subprocess_no_traceback(files):
    p = subprocess.run([sys.executable, "-m", "pam_rt.cli", "start", str(files / "utf16.yaml"),
                        "--socket", "/tmp/" + "x" * 200], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "UTF-16" in p.stderr


def test_socket_under_a_file_is_named(capsys, files):
    _one_line_error(capsys, ["stop", "--socket", str(files / "afile" / "s.sock")],
                    "socket", "afile", "Not a directory")
