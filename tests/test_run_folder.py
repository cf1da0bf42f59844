"""A --logdir or --run-name that cannot hold a new run folder: one line, exit 2, before any
process starts and before anything is created (docs/RELIABILITY.md)."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

import launch
import workers.supervisor as supervisor
from a3c_ptf.config import Config

ROOT = Path(__file__).resolve().parent.parent


def _cases(tmp: Path) -> list[tuple[list[str], str]]:
    (tmp / "a_file").write_text("not a folder\n")
    return [
        (["--logdir", str(tmp / "a_file")], "is a file; give a folder"),
        (["--logdir", str(tmp / "a_file" / "runs")], "cannot be created: "),
        (["--logdir", str(tmp / "runs"), "--run-name", "a/b"], "must be a plain folder name"),
        (["--logdir", str(tmp / "runs"), "--run-name", ".."], "must be a plain folder name"),
        (["--logdir", str(tmp / "runs"), "--run-name", "../../escape"], "plain folder name"),
        (["--logdir", str(tmp / "runs"), "--run-name", ""], "must be a plain folder name"),
    ]


def test_the_real_command_refuses_a_bad_run_folder_in_one_line(tmp_path):
    cases = _cases(tmp_path)
    start = time.monotonic()
    procs = [subprocess.Popen([sys.executable, str(ROOT / "launch.py"), "--algo", "a3c",
                               "--task", "grid-G1", "--workers", "1", *argv], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for argv, _ in cases]
    for (argv, message), p in zip(cases, procs):
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and out == "", (argv, out, err)
        assert len(err.splitlines()) == 1 and err.startswith("error: ") and message in err, \
            (argv, err)
    # Refused before torch is imported: well inside 5 s each, even all of them on a busy machine.
    assert time.monotonic() - start < 5 * len(cases)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing was created


@pytest.mark.parametrize("logdir, why", [
    ("x" * 300, "File name too long"),  # passes the early check; mkdir itself refuses it
    ("/proc/no_runs_here", "cannot create the run folder"),  # root may "write" /proc, not mkdir
])
def test_a_run_folder_that_mkdir_refuses_is_one_line(tmp_path, monkeypatch, capsys, logdir, why):
    def no_children(self):
        raise AssertionError("a bad run folder reached the point of starting processes")

    monkeypatch.setattr(supervisor.Supervisor, "start_children", no_children)
    monkeypatch.chdir(tmp_path)
    assert launch.main(["--algo", "a3c", "--task", "grid-G1", "--workers", "1",
                        "--logdir", logdir]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and why in err, err


def test_a_resumed_run_ignores_its_saved_logdir(tmp_path, monkeypatch, capsys):
    """A run folder moved elsewhere resumes even where its saved --logdir is now a file."""
    class Started(Exception):
        pass

    sup = supervisor.Supervisor(Config(algo="a3c", task="grid-G1", workers=1,
                                       logdir=str(tmp_path / "runs"), run_name="run"), quiet=True)
    sup.checkpoint()
    sup.board.close()
    (tmp_path / "runs" / "run").rename(tmp_path / "run")
    (tmp_path / "runs").rmdir()
    (tmp_path / "runs").write_text("a file where the saved logdir was\n")

    def started(self):
        raise Started

    monkeypatch.setattr(supervisor.Supervisor, "start_children", started)
    with pytest.raises(Started):
        launch.main(["--resume", str(tmp_path / "run")])
    assert capsys.readouterr().err == ""
