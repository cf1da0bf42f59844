"""``--serial`` (workers/serial.py): one process, the same run folder, the same rows for a seed."""
import csv

import numpy as np
import pytest

import launch

#: progress.csv's columns computed from wall time: the only ones two serial runs may differ in.
WALL_COLUMNS = {"wall_s", "sps", "updates_per_s"}


def _train(tmp_path, name, *args):
    code = launch.main(["--serial", "--task", "grid-gprime", "--seed", "1",
                        "--logdir", str(tmp_path), "--run-name", name, *args])
    assert code == 0
    return tmp_path / name


def _rows(run_dir):
    with open(run_dir / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_serial_ptf_a3c_is_deterministic(tmp_path):
    runs = [_train(tmp_path, name, "--algo", "ptf-a3c", "--total-steps", "20000")
            for name in ("first", "second")]
    first, second = (_rows(r) for r in runs)
    assert len(first) == len(second) > 90  # rows every total_steps // 100 env steps
    for a, b in zip(first, second):
        assert {k for k in a if a[k] != b[k]} <= WALL_COLUMNS, a["env_steps"]
    assert [int(r["env_steps"]) for r in first[:3]] == [200, 400, 600]
    assert any(r["q_loss"] for r in first)  # the option learner learned in the same process
    for name in ("progress.csv", "config.json", "checkpoint.pt", "policy.pt"):
        assert (runs[0] / name).is_file()
    assert list(runs[0].glob("events.out.tfevents.*"))


@pytest.mark.parametrize("algo", ["a3c", "ppo", "caps"])
def test_serial_runs_every_worker_kind(tmp_path, algo):
    rows = _rows(_train(tmp_path, algo, "--algo", algo, "--total-steps", "2000"))
    assert int(rows[-1]["env_steps"]) >= 2000 and len(rows) >= 3  # PPO: a row per rollout


@pytest.mark.parametrize("flags", [["--workers", "2"], ["--backend", "ray"]])
def test_serial_refuses_more_than_one_local_worker(tmp_path, capsys, flags):
    code = launch.main(["--serial", "--algo", "a3c", "--logdir", str(tmp_path), *flags])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--serial" in err[0] and "--workers 1" in err[0]


def test_a_continuous_run_stores_pis_std_and_its_saturation(tmp_path):
    run = tmp_path / "pinball"
    assert launch.main(["--serial", "--task", "pinball-g", "--seed", "1", "--algo", "a3c",
                        "--total-steps", "3000", "--logdir", str(tmp_path),
                        "--run-name", "pinball"]) == 0
    rows = [r for r in _rows(run) if r["action_std"]]
    assert rows
    for r in rows:
        assert 0 < float(r["action_std"]) < 5
        assert 0 <= float(r["mean_saturation"]) <= 1
    from experiments.option_values import option_values
    with pytest.raises(ValueError, match="no option network"):
        option_values(run)


def test_the_value_gate_is_stored_with_the_share_of_steps_it_opens(tmp_path):
    rows = _rows(_train(tmp_path, "gate", "--algo", "ptf-a3c", "--preset", "paper",
                        "--total-steps", "3000", "--transfer-gate", "value",
                        "--learning-starts", "300"))
    opened = [float(r["transfer_gate_open"]) for r in rows if r["transfer_gate_open"]]
    assert opened and all(0 <= v <= 1 for v in opened)
    # ... and the option values' level and spread beside π's V(s), on the same rows
    stored = [r for r in rows if r["transfer_gate_open"]]
    assert all(r["option_value"] and r["value"] and float(r["option_value_spread"]) >= 0
               for r in stored)
    # ... and the checkpoint's option values can be read back against π's V(s)
    from experiments.option_values import option_values
    out = option_values(tmp_path / "gate", episodes=1)
    assert out["states"] > 0 and np.isfinite(out["value"])
    assert list(out["options"]) == ["grid-G1", "grid-G2", "grid-G3", "grid-G4"]
    assert sum(share for _, share in out["options"].values()) == pytest.approx(1.0)


def test_the_worker_profile_ablation_runs_with_ptfs_parts_made_free():
    """benchmarks/worker_profile.py --plain --cache: the PTF worker still steps and updates with
    its message, sources and call-and-return replaced; the profiled mode still profiles."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "worker_profile.py"
    spec = importlib.util.spec_from_file_location("worker_profile_bench", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    n, spent, stats = bench.profile_worker("ptf-a3c", "grid-gprime", 200, plain=True,
                                           cached=bench.CACHEABLE, warmup=0)
    assert n >= 200 and spent > 0 and stats is None
    n, spent, stats = bench.profile_worker("ptf-a3c", "grid-gprime", 100, warmup=0)
    assert stats is not None and n >= 100
    # --parts: the timed methods' seconds, each within the rollouts' own
    w = bench.ProfiledWorker("ptf-a3c", "grid-gprime", warmup=0, parts=True)
    try:
        while w.steps < 100:
            w.rollout()
        # (Eq. (7)'s term is computed in the options' call where the sources are stacked)
        assert set(w.parts) == set(bench.PARTS) - {"transfer_term"} | {"attach"}
        assert 0 < sum(w.parts.values()) < w.spent
    finally:
        w.close()


def _saved_lr(run_dir) -> float:
    from a3c_ptf.checkpoint import load_checkpoint

    checkpoint, _ = load_checkpoint(run_dir)
    return checkpoint["optimizer"]["param_groups"][0]["lr"]


def test_the_annealed_rate_reaches_the_optimizer_and_a_resume_takes_a_new_one(tmp_path):
    """--lr-anneal linear sets the rate of every step (its last one is within a rollout of the
    budget's end: ≤ 32 of 2,000 steps left); --resume with --lr steps at the new rate, not at
    the one saved in the checkpoint's optimizer."""
    run = _train(tmp_path, "annealed", "--algo", "a3c", "--total-steps", "2000",
                 "--lr", "3e-4", "--lr-anneal", "linear")
    assert 0.0 <= _saved_lr(run) <= 3e-4 * 32 / 2000
    code = launch.main(["--serial", "--resume", str(run), "--total-steps", "3000",
                        "--lr", "1e-4", "--lr-anneal", "none"])
    assert code == 0
    assert _saved_lr(run) == 1e-4


def test_a_moved_run_resumes_in_its_new_folder_and_names_it_for_tensorboard(tmp_path, capsys):
    run = _train(tmp_path / "first", "moved", "--algo", "a3c", "--total-steps", "1000")
    (tmp_path / "second").mkdir()
    moved = run.rename(tmp_path / "second" / "moved")
    capsys.readouterr()
    assert launch.main(["--serial", "--resume", str(moved), "--total-steps", "2000"]) == 0
    out = capsys.readouterr().out
    assert f"tensorboard --logdir {tmp_path / 'second'})" in out  # not the saved --logdir
    assert int(_rows(moved)[-1]["env_steps"]) >= 2000 and not (tmp_path / "first" / "moved").exists()
