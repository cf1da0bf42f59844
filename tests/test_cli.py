"""Bad command-line input: one short message, a non-zero status, and no process started."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import launch
import workers.supervisor as supervisor
from tests.test_checkpoint import _evil_files

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def cli(tmp_path, monkeypatch, capsys):
    """Run ``launch.main`` in-process; fail the test if it would start any child process."""
    def no_children(self):
        raise AssertionError("bad input reached the point of starting processes")

    monkeypatch.setattr(supervisor.Supervisor, "start_children", no_children)

    def run(*argv: str) -> tuple[int, str]:
        try:
            code = launch.main([*argv, "--logdir", str(tmp_path / "runs")])
        except SystemExit as e:  # argparse's own errors
            code = e.code
        out = capsys.readouterr()
        return code, (out.out + out.err).strip()
    return run


BAD = [
    (["--workers", "0"], "--workers must be at least 1"),
    (["--lr", "-1"], "--lr must be > 0"),
    (["--transfer-cap", "0"], "--transfer-cap must be > 0"),
    (["--algo", "a3c", "--self-option", "true"], "--self-option adds an option to PTF's"),
    (["--execute-options", "1.5"], "--execute-options is a share of episodes: it must lie in"),
    (["--algo", "ptf-ppo", "--execute-options", "0.2"], "(allowed with ptf-a3c)"),
    (["--mask-active", "never"], "invalid choice: 'never'"),
    (["--lr", "nan"], "--lr must be"),
    (["--total-steps", "ten"], "expected an integer"),
    (["--env", "NoSuchEnv-v0"], "neither a domain (grid, pinball, reacher) nor a Gymnasium id"),
    (["--task", "grid-Z"], "unknown task 'grid-Z'; allowed: grid-G1"),
    (["--algo", "dqn"], "invalid choice: 'dqn' (choose from 'a3c', 'ptf-a3c'"),
    (["--transfer-weight", "some"], "invalid choice"),
    (["--sources", "/no/such/source.pt"], "--sources: /no/such/source.pt is not a file"),
    (["--resume", "/no/such/run"], "/no/such/run: no such run folder"),
    (["--evaluate", "/no/such/policy.pt", "--task", "grid-G1"], "no such file"),
    (["--env", "grid", "--task", "pinball-g"], "belongs to --env pinball"),
    (["--source-std-floor", "0.2", "--source-std-ceiling", "0.1"],
     "--source-std-ceiling (0.1) must be ≥ --source-std-floor (0.2), or 0 for none"),
    (["--source-std-ceiling", "-1"], "--source-std-ceiling must be ≥ 0"),
    (["--std-max", "-1"], "--std-max must be ≥ 0"),
    (["--std-min", "-0.1"], "--std-min must be ≥ 0"),
    (["--std-min", "0.5", "--std-max", "0.5"],
     "--std-min (0.5) must be below --std-max (0.5), or either 0 for none"),
]


@pytest.mark.parametrize("argv, message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_values_fail_in_one_line_before_any_process(cli, tmp_path, argv, message):
    code, out = cli(*argv)
    assert code != 0 and message in out, out
    assert len(out.splitlines()) <= 3, out
    assert not (tmp_path / "runs").exists()  # nothing was created either


def test_a_pickle_that_would_run_code_is_refused_everywhere(cli, tmp_path):
    target, files = _evil_files(tmp_path)
    run_dir = tmp_path / "evil_run"
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes(files[0].read_bytes())
    for argv in (["--resume", str(run_dir)], ["--evaluate", str(files[0]), "--task", "grid-G1"],
                 ["--evaluate", str(files[1]), "--task", "grid-G1"],
                 ["--algo", "ptf-a3c", "--task", "grid-g", "--sources", *map(str, files)]):
        code, out = cli(*argv)
        assert code == 2 and len(out.splitlines()) <= 3, out
        assert "refused to load" in out or "not a readable checkpoint" in out, out
    assert not target.exists()


def test_step_budgets_may_be_written_as_powers():
    ns = launch.build_parser().parse_args(["--total-steps", "10**9", "--replay-capacity", "1e6",
                                           "--workers", "2"])
    assert (ns.total_steps, ns.replay_capacity, ns.workers) == (10**9, 10**6, 2)


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--algo", "dqn"]])
def test_the_real_command_exits_non_zero_with_at_most_three_lines(argv, tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "launch.py"), *argv, "--logdir",
                        str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    lines = (p.stdout + p.stderr).strip().splitlines()
    assert p.returncode == 2 and 1 <= len(lines) <= 3, lines
