"""--env-kwargs: a JSON object of constructor arguments for any env, in training and --evaluate."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import launch

from a3c_ptf.config import Config
from workers.common import make_env

ROOT = Path(__file__).resolve().parent.parent


def _launch(*args, cwd):
    p = subprocess.run([sys.executable, str(ROOT / "launch.py"), *args], cwd=cwd,
                       capture_output=True, text=True, timeout=180)
    return p.returncode, (p.stdout + p.stderr).strip()


def test_kwargs_reach_a_gymnasium_env_and_a_named_task():
    env = make_env(Config(env="Pendulum-v1", env_kwargs='{"g": 5.0}'))
    assert env.unwrapped.g == 5.0
    task = make_env(Config(task="grid-G1", env_kwargs='{"goal_reward": 2.0}'))
    assert task.unwrapped.goal_reward == 2.0 and tuple(task.unwrapped.goal) == (3, 18)


@pytest.mark.parametrize("kwargs, message", [
    ('{"g": 5', "--env-kwargs is not valid JSON"),
    ("[5]", "--env-kwargs must be a JSON object"),
    ('{"gravity": 5}', "--env-kwargs do not fit Pendulum-v1: "),
])
def test_bad_kwargs_fail_in_one_line(tmp_path, capsys, kwargs, message):
    code = launch.main(["--algo", "a3c", "--env", "Pendulum-v1", "--env-kwargs", kwargs,
                        "--workers", "1", "--logdir", str(tmp_path / "runs")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: " + message) and len(err.splitlines()) == 1, err
    assert not (tmp_path / "runs").exists()


def test_training_and_evaluate_take_the_kwargs_and_refuse_unknown_ones(tmp_path):
    common = ("--env", "Pendulum-v1", "--env-kwargs", '{"g": 5.0}')
    code, out = _launch("--algo", "a3c", *common, "--workers", "1", "--total-steps", "600",
                        "--logdir", str(tmp_path), "--run-name", "r", cwd=tmp_path)
    assert code == 0, out
    code, out = _launch("--evaluate", str(tmp_path / "r" / "policy.pt"), *common,
                        "--episodes", "1", cwd=tmp_path)
    assert code == 0 and "discounted_return=" in out, out
    code, out = _launch("--evaluate", str(tmp_path / "r" / "policy.pt"), "--env", "Pendulum-v1",
                        "--env-kwargs", '{"gravity": 5}', "--episodes", "1", cwd=tmp_path)
    assert code == 2 and out == ("error: --env-kwargs do not fit Pendulum-v1: PendulumEnv."
                                 "__init__() got an unexpected keyword argument 'gravity'"), out
