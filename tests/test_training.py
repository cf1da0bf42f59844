"""End-to-end: short multi-process A3C runs write the tags, checkpoints, and resume from them."""
import queue

import pytest
import torch

from a3c_ptf.checkpoint import load_checkpoint
from a3c_ptf.config import Config
from a3c_ptf.contract import Kind
from tests.tb import scalars
from workers.supervisor import train

A3C_TAGS = {"charts/discounted_return", "charts/episodic_return", "charts/episodic_length",
            "charts/SPS", "losses/policy_loss", "losses/value_loss", "losses/entropy"}


def _config(tmp_path, **kw):
    base = dict(algo="a3c", task="grid-G1", workers=2, total_steps=4000, logdir=str(tmp_path),
                run_name="run", log_every=0.3, checkpoint_every=1.0, seed=3)
    return Config(**{**base, **kw})


def test_two_worker_run_writes_tags_and_a_checkpoint_that_resume_continues(tmp_path):
    assert train(_config(tmp_path), quiet=True) == 0
    run = tmp_path / "run"
    tags = scalars(run)
    assert A3C_TAGS <= set(tags), A3C_TAGS - set(tags)
    ckpt, _ = load_checkpoint(run)
    first = ckpt["counters"]
    # Both workers stop at the budget, overshooting by at most one rollout each.
    assert 4000 <= first["env_steps"] <= 4000 + 2 * 32
    assert first["updates"] >= 4000 // 32 and first["episodes"] > 0
    assert (run / "policy.pt").exists() and (run / "progress.csv").exists()

    resumed = Config.from_dict({**ckpt["config"], "total_steps": 8000})
    assert train(resumed, resume=str(run), quiet=True) == 0
    ckpt2, _ = load_checkpoint(run)
    assert ckpt2["counters"]["env_steps"] >= 8000
    assert ckpt2["counters"]["updates"] > first["updates"]
    # The Adam step count went on from the saved one (lock-free increments may lose a few).
    step = next(iter(ckpt2["optimizer"]["state"].values()))["step"]
    assert float(step) >= 0.9 * ckpt2["counters"]["updates"]  # Hogwild may lose a few
    steps = [s for s, _ in scalars(run)["charts/SPS"]]
    assert max(steps) >= 8000 and min(s for s in steps if s > first["env_steps"]) > first["env_steps"]


def test_one_worker_runs_with_the_same_seed_end_with_the_same_weights(tmp_path):
    # With one worker nothing races: the seed fixes the initial weights, the env, the actions.
    def final_actor(name, seed):
        assert train(_config(tmp_path, workers=1, total_steps=1500, run_name=name, seed=seed),
                     quiet=True) == 0
        return load_checkpoint(tmp_path / name)[0]["actor"]

    a, b, c = final_actor("a", 5), final_actor("b", 5), final_actor("c", 6)
    assert all(a[k].equal(b[k]) for k in a)
    assert not all(a[k].equal(c[k]) for k in a)


def _rows(path):
    import csv
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_rows_by_env_steps_land_within_one_rollout_of_each_multiple(tmp_path):
    """--log-every-steps 2000: a row (and TensorBoard point) per 2000 env steps of all workers."""
    config = _config(tmp_path, total_steps=20000, log_every_steps=2000, log_every=1e9)
    assert train(config, quiet=True) == 0
    rows = _rows(tmp_path / "run" / "progress.csv")
    steps = [int(r["env_steps"]) for r in rows]
    assert len(rows) >= 10, steps
    for k in range(1, 11):  # each multiple has a row at most one rollout per worker after it
        assert any(0 <= s - 2000 * k <= 2 * config.t_max for s in steps), (k, steps)
    sps_points = [s for s, _ in scalars(tmp_path / "run")["charts/SPS"]]
    assert sps_points == steps


def test_progress_rows_keep_the_ptf_diagnostics(tmp_path):
    """Every diagnostic a verdict may need is a progress.csv column, filled for a PTF run."""
    config = _config(tmp_path, algo="ptf-a3c", task="grid-g", workers=1, total_steps=6000,
                     learning_starts=500, log_every_steps=1500, log_every=1e9)
    assert train(config, quiet=True) == 0
    rows = _rows(tmp_path / "run" / "progress.csv")
    filled = {k for r in rows for k, v in r.items() if v != ""}
    wanted = {"policy_loss", "value_loss", "transfer_loss", "entropy", "grad_norm", "f", "beta",
              "transfer_weight", "epsilon", "option_switch_frequency", "batches_dropped",
              "transitions_received", "q_loss", "termination_loss", "updates_per_transition"} | {f"option_share_grid-G{i}" for i in range(1, 5)}
    assert wanted <= filled, wanted - filled
    shares = [sum(float(r[f"option_share_grid-G{i}"]) for i in range(1, 5))
              for r in rows if r["option_share_grid-G1"]]
    assert shares and all(abs(s - 1) < 1e-4 for s in shares)


def test_policy_snapshots_are_written_every_n_steps(tmp_path):
    """--policy-snapshot-every N writes loadable source files (sources/train.py depends on it)."""
    from a3c_ptf.sources import load_source
    from workers.common import make_env

    config = _config(tmp_path, workers=1, total_steps=3000, policy_snapshot_every=1000)
    assert train(config, quiet=True) == 0
    snaps = sorted((tmp_path / "run" / "snapshots").glob("policy_*.pt"))
    assert [p.name for p in snaps] == [f"policy_{n}.pt" for n in (1000, 2000, 3000)]
    load_source(snaps[0], make_env(config))


def test_snapshots_due_at_once_are_all_written_also_in_the_turn_that_ends_the_run(tmp_path):
    # A driver loop that fell behind (a busy machine) sees 1,000 → 3,000 steps in one turn, and
    # that turn also spends the budget: policy_2000 and policy_3000 are both due, and written.
    from a3c_ptf.contract import Counter
    from workers.driver import RunBase

    class Lagging(RunBase):
        config = Config(algo="a3c", total_steps=3000, policy_snapshot_every=1000,
                        checkpoint_every=1e9)
        run_dir, fatal = tmp_path, None
        seen = iter([0, 1000, 3000])

        def __init__(self):
            self.steps = 0
            self.counters = self
            self.written = []

        def get(self, name):
            assert name in (Counter.ENV_STEPS, Counter.EPISODES)
            return self.steps if name == Counter.ENV_STEPS else 0

        def _take_in(self):
            self.steps = next(self.seen)

        def _stopped(self):
            return False

        def _snapshot_is_finite(self):
            return True

        def save_policy(self, path):
            self.written.append((path.name, self.steps))

    run = Lagging()
    run.drive()
    assert run.written == [("policy_1000.pt", 1000), ("policy_2000.pt", 3000),
                           ("policy_3000.pt", 3000)]


def test_the_policy_report_gives_pis_std_and_the_share_of_saturated_means():
    from torch.distributions import Categorical, Normal

    from workers.policy_worker import PolicyWorker

    dist = Normal(torch.tensor([[0.995, 0.2], [-0.999, 0.98]]), torch.tensor([[0.3, 0.5], [0.1, 0.7]]))
    report = PolicyWorker.policy_report(dist)
    assert report["action_std"] == pytest.approx(0.4)
    assert report["mean_saturation"] == pytest.approx(0.5)  # 0.995 and −0.999 are past tanh 2.5 ≈ 0.987
    assert PolicyWorker.policy_report(Categorical(logits=torch.zeros(2, 3))) == {}


class _StepCounters:
    """The supervisor's counters as a MetricsBoard reads them: env steps only, set by hand."""

    def __init__(self, value: int):
        self.value = value

    def get(self, name):
        from a3c_ptf.contract import Counter
        return self.value if name == Counter.ENV_STEPS else 0

    def snapshot(self):
        return {"env_steps": self.value, "episodes": 0, "batches_dropped": 0,
                "transitions_received": 0}


def test_a_late_row_mark_does_not_write_the_row_twice(tmp_path):
    """A worker bumps the step counter before its row mark arrives; the supervisor may write the
    row from the counter first. The late mark must not add a second row at the same count."""
    import queue as queue_module

    from a3c_ptf.contract import Counter, Kind
    from workers.metrics import MetricsBoard

    counters, q = _StepCounters(0), queue_module.Queue()
    config = _config(tmp_path, log_every_steps=5000, log_every=1e9)
    board = MetricsBoard(tmp_path, config, counters, [], quiet=True)
    counters.value = 5012  # the counter has crossed 5000; the mark is still in flight
    assert board.due()
    board.log_if_due()
    q.put({"kind": Kind.ROW, Counter.ENV_STEPS: 5012})
    board.drain(q)
    assert not board.due()
    board.log_if_due()
    counters.value = 10_020
    q.put({"kind": Kind.ROW, Counter.ENV_STEPS: 10_020})
    board.drain(q)
    assert board.due()
    board.log_if_due()
    board.close()
    assert [int(r["env_steps"]) for r in _rows(tmp_path / "progress.csv")] == [5012, 10_020]


@pytest.mark.parametrize("last_count, late, rows", [(10_020, False, [10_020]),
                                                     (10_500, False, [10_020, 10_500]),
                                                     (10_020, True, [10_020, 10_020])])
def test_the_final_row_is_written_once(tmp_path, last_count, late, rows):
    """The row forced at the end of a run is skipped when the last row already has its count,
    unless reports arrived after it (a worker's last losses come after its last step)."""
    from workers.metrics import MetricsBoard

    counters = _StepCounters(10_020)
    board = MetricsBoard(tmp_path, _config(tmp_path, log_every_steps=5000, log_every=1e9),
                         counters, [], quiet=True)
    board.log_if_due()
    counters.value = last_count
    if late:
        q = queue.Queue()
        q.put({"kind": Kind.LOSSES, "who": 0, "policy_loss": 0.25})
        board.drain(q)
    board.close(final=True)
    written = _rows(tmp_path / "progress.csv")
    assert [int(r["env_steps"]) for r in written] == rows
    assert [r["policy_loss"] for r in written][-1] == ("0.25" if late else "")
