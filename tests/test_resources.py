"""A run that does not fit the machine is refused before any process starts (issue 17)."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from a3c_ptf.config import Config
from workers import resources
from workers.option_learner import ReplayBuffer, replay_bytes

ROOT = Path(__file__).resolve().parent.parent


def test_the_process_limit_counts_the_learner_and_can_be_raised_or_lifted():
    resources.check_processes(Config(algo="ptf-a3c", workers=15), cores=2)  # 16 = 8 × 2
    with pytest.raises(ValueError, match=r"needs 17 processes \(16 workers \+ the option "
                                         r"learner\) but this machine has 2 CPU cores.*"
                                         r"--max-procs-per-core"):
        resources.check_processes(Config(algo="ptf-a3c", workers=16), cores=2)
    resources.check_processes(Config(algo="a3c", workers=16), cores=2)  # no learner
    resources.check_processes(Config(algo="a3c", workers=17, max_procs_per_core=9), cores=2)
    resources.check_processes(Config(algo="a3c", workers=10**4, max_procs_per_core=0), cores=2)
    with pytest.raises(ValueError, match="--max-procs-per-core must be ≥ 0"):
        Config(max_procs_per_core=-1).validate()


def test_the_memory_estimate_is_what_a_full_replay_buffer_holds():
    obs, act = gym.spaces.Box(-1, 1, (7,)), gym.spaces.Box(-1, 1, (3,))
    cfg = Config(algo="ptf-a3c", replay_capacity=1000)
    buf = ReplayBuffer(1000, 7, (3,), 4, np.float32)
    held = sum(getattr(buf, k).nbytes for k in ("obs", "next_obs", "actions", "rewards",
                                                 "terminated", "options", "masks"))
    assert resources.memory_needed_bytes(cfg, obs, act, 4, shared_bytes=5) == held + 5
    assert held == replay_bytes(1000, 7, (3,), 4) == 1000 * (4 * 7 * 2 + 4 * 3 + 4 + 4 + 8 + 4 * 4)
    caps = Config(algo="caps", caps_replay_capacity=10, replay_capacity=10**9)
    assert resources.memory_needed_bytes(caps, obs, act, 4) == replay_bytes(10, 7, (3,), 4)
    assert resources.memory_needed_bytes(Config(algo="a3c"), obs, act, 0, 9) == 9
    with pytest.raises(ValueError, match=r"needs 2\.0 GiB of memory .* but 1\.0 GiB are "
                                         r"available; lower --replay-capacity"):
        resources.check_memory(2 << 30, cfg, available=1 << 30)
    resources.check_memory(1 << 30, cfg, available=1 << 30)


def test_available_memory_falls_back_when_proc_meminfo_is_absent(monkeypatch):
    assert resources.available_memory_bytes() > 0
    real_open = open

    def no_meminfo(path, *a, **kw):
        if path == "/proc/meminfo":
            raise FileNotFoundError(path)
        return real_open(path, *a, **kw)

    monkeypatch.setattr("builtins.open", no_meminfo)
    assert resources.available_memory_bytes() > 0  # from sysconf
    def no_sysconf(name):
        raise ValueError(name)

    monkeypatch.setattr(resources.os, "sysconf", no_sysconf)
    assert resources.available_memory_bytes() is None
    resources.check_memory(1 << 60, Config())  # unknown: not refused


@pytest.fixture(scope="module")
def import_s() -> float:
    """How long a bare ``import torch`` takes on this machine now (the refusal needs one)."""
    started = time.monotonic()
    subprocess.run([sys.executable, "-c", "import torch"], check=True, timeout=120)
    return time.monotonic() - started


@pytest.mark.parametrize("argv, message", [
    (["--workers", "1000", "--total-steps", "10"], "1001 processes"),
    (["--replay-capacity", "10**11", "--total-steps", "10"], "GiB are available"),
    (["--algo", "caps", "--caps-replay-capacity", "1e11", "--total-steps", "10"],
     "lower --caps-replay-capacity"),
], ids=["workers", "replay", "caps-replay"])
def test_a_run_too_big_for_the_machine_is_refused_in_one_line_within_5_s(argv, message,
                                                                         tmp_path, import_s):
    started = time.monotonic()
    p = subprocess.run([sys.executable, str(ROOT / "launch.py"), *argv, "--logdir",
                        str(tmp_path / "runs")], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    took = time.monotonic() - started
    assert p.returncode == 2 and p.stdout == "", (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in p.stderr and not (tmp_path / "runs").exists()
    # 5 s on a quiet machine (torch imports in ~2 s); a machine so busy that the import alone
    # takes longer stretches the limit with it, while a run that started would take far longer.
    limit = max(5.0, 2 * import_s)
    assert took < limit, f"the refusal took {took:.1f} s (limit {limit:.1f} s)"


def test_a_refused_run_stops_the_forkserver_it_started_rather_than_wait_for_its_preload():
    # Left running, the server's preload (1-2 s) would hold the launcher's stdout and stderr
    # open after the one-line refusal, and a caller reading them would wait for it.
    child = """
import multiprocessing as mp, os, sys
if "forkserver" not in mp.get_all_start_methods():
    print("no forkserver"); sys.exit()
import multiprocessing.forkserver as forkserver
from workers.process_start import start_context, start_server, stop_server
stop_server()  # none running: nothing to do
start_server(start_context())
pid = forkserver._forkserver._forkserver_pid
assert pid is not None
stop_server()
try:
    os.kill(pid, 0)
    print("still running")
except ProcessLookupError:
    print("stopped", forkserver._forkserver._forkserver_pid)
"""
    p = subprocess.run([sys.executable, "-c", child], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    if p.stdout.strip() == "no forkserver":
        pytest.skip("this OS has no forkserver")
    assert p.stdout.strip() == "stopped None", p.stdout
