"""PTF-A3C across processes: transitions reach the learner's buffer; its updates reach workers."""
import os
import time

import numpy as np
import torch
import torch.multiprocessing as mp

from a3c_ptf.config import Config
from a3c_ptf.networks import Actor, Critic, OptionNetwork
from a3c_ptf.shared import ParameterStore, SharedAdam
from tests.fakes import fake_sources
from tests.tb import scalars
from workers.common import RunContext, SharedCounters
from workers.option_learner import OptionLearner
from workers.seams import LocalSeams
from workers.supervisor import train

import gymnasium as gym

OBS, N = 53, 2


def _batch(seed: int, t: int = 5):
    rng = np.random.default_rng(seed)
    return (rng.random((t, OBS), dtype=np.float32), rng.integers(0, 4, t),
            rng.random(t, dtype=np.float32), rng.random((t, OBS), dtype=np.float32),
            np.array([0] * (t - 1) + [1], np.float32), rng.integers(0, N, t),
            np.ones((t, N), np.float32))


def _worker_pushes(ctx, seed):
    LocalSeams(ctx).push_transitions(_batch(seed))


def _worker_pulls(ctx, out):
    net = OptionNetwork(OBS, N)
    version = LocalSeams(ctx).pull_option_network(net)
    out.put((version, [p.detach().numpy().copy() for p in net.parameters()]))  # not tensors: their fds die with us


def _context(spawn, **cfg):
    config = Config(algo="ptf-a3c", task="grid-gprime", learning_starts=5, option_update_ratio=1.0,
                    **cfg)
    space = gym.spaces.Discrete(4)
    actor, critic = Actor(OBS, space), Critic(OBS)
    net = OptionNetwork(OBS, N)
    store = ParameterStore(net)
    return RunContext(config, actor, critic, SharedAdam(list(actor.parameters())), SharedCounters(spawn),
                      metrics=spawn.Queue(), stop=spawn.Event(), obs_dim=OBS, action_shape=(),
                      discrete=True, n_options=N, option_store=store,
                      transitions=spawn.Queue(maxsize=4))


def test_a_pushed_batch_arrives_in_the_buffer_and_an_update_reaches_a_worker():
    spawn = mp.get_context("spawn")
    ctx = _context(spawn)
    p = spawn.Process(target=_worker_pushes, args=(ctx, 7))
    p.start()
    p.join(30)
    assert p.exitcode == 0
    learner = OptionLearner(ctx)
    assert learner.drain(timeout=5.0) == 1
    expected = _batch(7)
    b = learner.buffer
    assert b.size == 5
    np.testing.assert_array_equal(b.obs[:5], expected[0])
    np.testing.assert_array_equal(b.actions[:5], expected[1])
    np.testing.assert_array_equal(b.next_obs[:5], expected[3])
    np.testing.assert_array_equal(b.terminated[:5], expected[4])
    np.testing.assert_array_equal(b.options[:5], expected[5])
    assert ctx.counters.get("batches_pushed") == 1 and ctx.counters.get("transitions_received") == 5
    # Learning started (learning_starts=5), so the learner updates and publishes a new version.
    before = [p.detach().clone() for p in learner.net.parameters()]
    assert learner.update_values(3) == 3
    version = ctx.option_store.publish(learner.net)
    after = [p.detach().clone() for p in learner.net.parameters()]
    assert any(not torch.equal(a, b) for a, b in zip(before, after))
    out = spawn.Queue()
    p = spawn.Process(target=_worker_pulls, args=(ctx, out))
    p.start()
    got_version, params = out.get(timeout=30)
    p.join(30)
    assert got_version == version
    for a, b in zip(params, after):
        np.testing.assert_array_equal(a, b.numpy())


def test_a_learner_stopped_before_it_ran_still_learns_from_the_queue_and_reports():
    # A short run can end while the spawned learner is still importing torch: what the workers
    # pushed must still be learned from and reported, not silently lost with the report.
    spawn = mp.get_context("spawn")
    ctx = _context(spawn)
    for i in range(3):  # from a child, as in a run: its exit flushes the queue's feeder thread
        p = spawn.Process(target=_worker_pushes, args=(ctx, i))
        p.start()
        p.join(30)
    learner = OptionLearner(ctx)
    ctx.stop.set()
    learner.run()
    assert learner.buffer.size == 15 and learner.updates == 15  # ratio 1, the first batch counts
    report = ctx.metrics.get(timeout=5)
    assert report["kind"] == "option" and report["q_loss"] is not None
    assert ctx.option_store.version > 0


def test_a_full_queue_drops_the_batch_and_counts_it():
    spawn = mp.get_context("spawn")
    ctx = _context(spawn)
    seams = LocalSeams(ctx)
    results = [seams.push_transitions(_batch(i)) for i in range(6)]
    assert results == [True] * 4 + [False] * 2
    assert ctx.counters.get("batches_pushed") == 6 and ctx.counters.get("batches_dropped") == 2


PTF_TAGS = {"losses/transfer_loss", "ptf/f", "ptf/beta", "ptf/option_switch_frequency",
            "ptf/option_share/a", "ptf/option_share/b", "option/q_loss",
            "option/termination_loss", "option/updates_per_s", "option/queue_backlog",
            "option/updates_per_transition"}


def test_ptf_a3c_run_writes_every_ptf_and_option_tag(tmp_path):
    paths = fake_sources(tmp_path, names=("a", "b"))
    cfg = Config(algo="ptf-a3c", task="grid-gprime", workers=2, total_steps=6000,
                 logdir=str(tmp_path), run_name="run", log_every=0.3, sources=paths,
                 learning_starts=300, seed=5)
    assert train(cfg, quiet=True) == 0
    tags = scalars(tmp_path / "run")
    assert PTF_TAGS <= set(tags), PTF_TAGS - set(tags)
    f_values = [v for _, v in tags["ptf/f"]]
    assert all(0.9 < v <= 0.9976 for v in f_values)  # f(t) = (1 + tanh(3 - t/1000)) / 2, t ≤ 100
    shares = [tags[f"ptf/option_share/{n}"][-1][1] for n in "ab"]
    assert abs(sum(shares) - 1) < 1e-5


def test_the_replay_ring_wraps_around_and_keeps_the_newest():
    from workers.option_learner import ReplayBuffer
    buf = ReplayBuffer(5, OBS, (), N, np.int64)
    for start, n in ((0, 3), (3, 4)):  # 3 rows, then 4 more: two of them wrap to the front
        rows = np.arange(start, start + n)
        buf.add(np.repeat(rows[:, None], OBS, 1).astype(np.float32), rows, rows.astype(np.float32),
                np.zeros((n, OBS), np.float32), np.zeros(n, np.float32), rows % N,
                np.ones((n, N), np.float32))
    assert buf.size == 5 and buf.cursor == 2
    np.testing.assert_array_equal(buf.actions, [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.obs[:, 0], [5, 6, 2, 3, 4])


def test_per_transition_termination_updates_step_once_per_non_terminal_transition():
    """--termination-updates transition: Alg. 1 l. 19–20, one Eq. (5) step per transition."""
    spawn = mp.get_context("spawn")
    steps = {}
    for mode in ("batch", "transition"):
        ctx = _context(spawn, termination_updates=mode)
        learner = OptionLearner(ctx)
        learner.receive(*_batch(3, t=6))
        steps[mode] = learner.stats["n_term"]
    assert steps == {"batch": 1, "transition": 5}  # 6 transitions, the last one terminated


def test_a_termination_batch_holds_the_arrivals_and_steps_once_on_all_of_them():
    """--termination-batch 10: batches of 5 non-terminal transitions each; the step comes with the
    second, on all 10, and moves the network as one step on the two batches joined."""
    spawn = mp.get_context("spawn")
    held = OptionLearner(_context(spawn, termination_batch=10))
    joined = OptionLearner(_context(spawn))  # the same seed: the same network
    first, second = _batch(3, t=6), _batch(4, t=6)  # each: 5 non-terminal, the last terminated
    held.receive(*first)
    assert held.stats["n_term"] == 0 and held.n_held == 5
    held.receive(*second)
    assert held.stats["n_term"] == 1 and held.n_held == 0
    joined.received_at_start = 0
    joined.update_termination(np.concatenate([first[3][:5], second[3][:5]]), np.zeros(10),
                              np.concatenate([first[5][:5], second[5][:5]]))
    assert joined.stats["n_term"] == 1
    for a, b in zip(held.net.parameters(), joined.net.parameters()):
        torch.testing.assert_close(a, b)
    assert not torch.equal(held.net.beta_head.weight, OptionLearner(_context(
        spawn)).net.beta_head.weight)  # the step moved β


def test_a_learner_with_the_default_capacity_takes_its_first_batch_within_a_second():
    from workers.channels import LaneQueue
    from workers.option_learner import ReplayBuffer, replay_bytes

    spawn = mp.get_context("spawn")
    ctx = _context(spawn)
    assert ctx.config.replay_capacity == 10**6  # the default: 0.43 GiB when full
    ctx.transitions = LaneQueue(["MainProcess"], 1 << 20)
    ctx.transitions.put_nowait(_batch(3))
    started = time.monotonic()
    learner = OptionLearner(ctx)
    assert learner.drain() == 1
    assert time.monotonic() - started < 1.0
    np.testing.assert_array_equal(learner.buffer.obs[:5], _batch(3)[0])
    # Its memory is taken as it fills, not at construction; replay_bytes is what a full one holds.
    rss = _rss_bytes()
    big = ReplayBuffer(10**7, OBS, (), N, np.int64)
    assert _rss_bytes() - rss < 100 << 20
    full = sum(getattr(big, k).nbytes for k in ("obs", "next_obs", "actions", "rewards",
                                                 "terminated", "options", "masks"))
    assert replay_bytes(10**7, OBS, (), N, np.int64) == full > 4 << 30


def _rss_bytes() -> int:
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_a_30000_step_ptf_a3c_run_logs_every_option_tag_and_drops_no_batch(tmp_path):
    # The learner's default capacity and learning_starts, the shipped grid sources.
    cfg = Config(algo="ptf-a3c", task="grid-gprime", workers=2, total_steps=30_000,
                 logdir=str(tmp_path), run_name="run", log_every=0.5, seed=3)
    assert train(cfg, quiet=True) == 0
    tags = scalars(tmp_path / "run")
    option_tags = {t for t in PTF_TAGS if t.startswith("option/")} | {"option/batches_dropped"}
    assert option_tags <= set(tags), option_tags - set(tags)
    assert max(v for _, v in tags["option/batches_dropped"]) == 0
    assert max(v for _, v in tags["option/updates_per_s"]) > 0
    # The compiled option-value step, loaded in the learner's background thread (numba's cache
    # is warm by now: tests/test_option_kernel.py compiled it), took over from numpy's.
    assert tags["option/compiled_step"][-1][1] == 1.0


def test_only_a_run_that_compiles_has_its_forkserver_set_up_numbas_jit():
    # workers/jit_warmup.py goes first into the server's preload for PTF and Deep-CAPS runs
    # (their children would each set the JIT up at once), and not into an A3C run's.
    import multiprocessing.forkserver as forkserver

    from workers.process_start import start_context

    if "forkserver" not in mp.get_all_start_methods():
        return
    start_context(compiles=True)
    preload = list(forkserver._forkserver._preload_modules)
    assert preload[0] == "workers.jit_warmup" and "workers.option_learner" in preload
    start_context(compiles=False)
    assert "workers.jit_warmup" not in forkserver._forkserver._preload_modules


def test_the_launcher_starts_the_forkserver_before_it_imports_torch(tmp_path):
    # The main job's default (PTF-A3C on pinball, its sources from the preset) and a grid run:
    # the server's preload overlaps the launcher's own torch import only if that comes after.
    import subprocess
    import sys
    from pathlib import Path

    child = """
import sys
import launch
import workers.process_start as process_start

def record(ctx):
    print("torch imported" if "torch" in sys.modules else "torch not imported")
    raise SystemExit(0)

process_start.start_server = record
launch.main(sys.argv[1:])
"""
    root = Path(__file__).resolve().parent.parent
    for argv in (["--env", "pinball", "--workers", "2"], ["--task", "grid-gprime"]):
        p = subprocess.run([sys.executable, "-c", child, *argv, "--logdir",
                            str(tmp_path / "runs")], cwd=root, capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 0 and p.stdout.strip() == "torch not imported", (argv, p.stdout,
                                                                                p.stderr)
    # A --serial run has no children, so no server (its preload would take the other core).
    p = subprocess.run([sys.executable, "-c", child, "--task", "grid-G1", "--algo", "a3c",
                        "--serial", "--total-steps", "64", "--logdir", str(tmp_path / "runs")],
                       cwd=root, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "torch" not in p.stdout, (p.stdout, p.stderr)
