"""Reliability (issue 6): channels a killed process cannot wedge, supervised restarts, signals,
NaN stops, and resume after ``kill -9``. The run-level tests start ``launch.py`` as a subprocess
and find its children through the run folder's ``children.json``."""
from __future__ import annotations

import csv
import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from a3c_ptf.checkpoint import load_checkpoint
from a3c_ptf.config import Config
from a3c_ptf.networks import OptionNetwork
from a3c_ptf.shared import ParameterStore
from tests.fakes import fake_sources
from workers.channels import LaneQueue, StopFlag, release_orphaned_lock
from workers.common import SharedCounters

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


# --- channels ---------------------------------------------------------------------------------
def test_lane_queue_round_trip_full_and_wrap_around():
    q = LaneQueue(["MainProcess"], lane_bytes=4096, max_messages=3)
    with pytest.raises(queue.Empty):
        q.get_nowait()
    for i in range(3):
        q.put_nowait({"i": i, "a": np.arange(i + 1)})
    with pytest.raises(queue.Full):  # the message limit
        q.put_nowait({"i": 3})
    assert q.qsize() == 3
    assert [q.get_nowait()["i"] for _ in range(3)] == [0, 1, 2] and q.empty()
    # Messages of ~1.5 KB in a 4 KB ring: the writer wraps to the start many times over.
    for i in range(50):
        q.put_nowait(np.full(190, i, np.float64))
        assert float(q.get(timeout=1.0)[0]) == i
    with pytest.raises(queue.Full):  # the byte limit: two messages of 1.5 KB fill most of it
        for _ in range(3):
            q.put_nowait(np.zeros(190))
    with pytest.raises(ValueError, match="does not fit"):
        LaneQueue(["MainProcess"], lane_bytes=4096).put_nowait(np.zeros(1000))


def test_a_tuple_of_arrays_crosses_a_lane_raw_and_arrives_as_it_was_put():
    """A rollout's transitions go without pickling (workers/channels.py); every dtype, shape,
    an empty array and a strided view come back equal, between pickled messages, across wraps."""
    q = LaneQueue(["MainProcess"], lane_bytes=4096)
    rng = np.random.default_rng(0)
    for i in range(40):
        batch = (rng.random((5, 3), dtype=np.float32), rng.integers(0, 4, 5),
                 rng.random(5), np.arange(12, dtype=np.int32).reshape(3, 4)[:, ::2],
                 rng.random(4) < 0.5, np.zeros((0, 3), np.float32), np.float32(i) * np.ones(()),
                 np.arange(7, dtype=np.uint8))
        q.put_nowait(batch)
        q.put_nowait({"i": i})
        q.put_nowait((np.ones(2), "not an array"))  # pickled
        got = q.get_nowait()
        assert type(got) is tuple and len(got) == len(batch)
        for a, b in zip(got, batch):
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
        assert q.get_nowait() == {"i": i}
        assert q.get_nowait()[1] == "not an array" and q.empty()


def test_lane_queue_only_named_processes_may_put():
    with pytest.raises(ValueError, match="has no lane"):
        LaneQueue(["worker-0"]).put_nowait(1)


def test_a_message_whose_writer_died_before_publishing_is_invisible():
    q = LaneQueue(["MainProcess"], lane_bytes=4096)
    q.put_nowait("first")
    # A producer killed between writing its bytes and moving its head: bytes, no publication.
    head = int(q._p[0, 0])
    q._bytes[0, head + 8:head + 108] = 7
    q._words[0, head // 8] = 100
    assert q.get_nowait() == "first"
    with pytest.raises(queue.Empty):
        q.get_nowait()
    q.put_nowait("after")  # the restarted producer simply writes over it
    assert q.get_nowait() == "after"


def _producer(q: LaneQueue, n: int) -> None:
    for i in range(n):
        q.put((mp.current_process().name, i, np.full(2000, i, np.float32)))  # > a pipe's 4 KB


def _consumer_that_gets_killed(q: LaneQueue, started: StopFlag) -> None:
    started.set()
    while True:
        try:
            q.get(timeout=0.05)  # where a multiprocessing.Queue's reader holds its lock
        except queue.Empty:
            pass


def test_a_consumer_killed_while_waiting_leaves_the_queue_usable():
    """The failure seen with multiprocessing.Queue: a SIGKILLed learner wedged its successor."""
    spawn = mp.get_context("spawn")
    q = LaneQueue(["worker-0"], lane_bytes=1 << 20)
    started = StopFlag()
    consumer = spawn.Process(target=_consumer_that_gets_killed, args=(q, started))
    consumer.start()
    assert started.wait(60)
    time.sleep(0.2)
    os.kill(consumer.pid, signal.SIGKILL)
    consumer.join(10)
    producer = spawn.Process(target=_producer, args=(q, 20), name="worker-0")
    producer.start()
    got = [q.get(timeout=60) for _ in range(20)]
    producer.join(30)
    assert producer.exitcode == 0
    assert [(name, i) for name, i, _ in got] == [("worker-0", i) for i in range(20)]
    assert all(float(a[-1]) == i for _, i, a in got)


def test_stop_flag():
    flag = StopFlag()
    assert not flag.is_set() and not flag.wait(0.01)
    flag.set()
    assert flag.is_set() and flag.wait(0)


def _hold_lock(counters: SharedCounters, held: StopFlag) -> None:
    counters._array.get_lock().acquire()
    held.set()
    time.sleep(120)


def test_a_counters_lock_held_by_a_killed_child_is_released():
    spawn = mp.get_context("spawn")
    counters, held = SharedCounters(spawn), StopFlag()
    child = spawn.Process(target=_hold_lock, args=(counters, held))
    child.start()
    assert held.wait(60)
    os.kill(child.pid, signal.SIGKILL)
    child.join(10)
    assert release_orphaned_lock(counters._array.get_lock(), wait_s=0.5)
    counters.add(env_steps=5)
    assert counters.get("env_steps") == 5
    assert not release_orphaned_lock(counters._array.get_lock(), wait_s=0.5)  # free: untouched


# --- ParameterStore after a writer died mid-publish ---------------------------------------------
def test_parameter_store_recover_after_a_writer_died_inside_publish():
    net = OptionNetwork(4, 2)
    store = ParameterStore(net)
    assert store.publish(net) == 1
    assert not store.recover()  # nothing to do: even
    store._seq.add_(1)  # what publish leaves behind when killed between its two increments
    with torch.no_grad():
        store._tensors[0].fill_(0.5)  # and some of the values already copied
    with pytest.raises(TimeoutError):
        store.pull_into(OptionNetwork(4, 2), timeout_s=0.2)
    assert store.recover()
    reader = OptionNetwork(4, 2)
    assert store.pull_into(reader, timeout_s=1.0) == 2  # a new version: readers re-pull
    assert float(next(reader.parameters()).detach().mean()) == 0.5
    # A new writer's publications are whole again, and versions count up by one.
    assert store.publish(net) == 3
    assert store.pull_into(reader, timeout_s=1.0) == 3
    assert all(torch.equal(a, b) for a, b in zip(reader.parameters(), net.parameters()))


# --- whole runs, as the user starts them --------------------------------------------------------
class Run:
    """``launch.py`` in its own session (so a test can signal or kill the whole group)."""

    def __init__(self, tmp_path: Path, *args: str, name: str = "run"):
        self.dir = tmp_path / "runs" / name
        self.out = tmp_path / f"{name}.out"
        self.old_rows = len(self._rows())  # a resumed run appends to progress.csv
        self.proc = subprocess.Popen(
            [PYTHON, str(ROOT / "launch.py"), "--logdir", str(tmp_path / "runs"), "--run-name",
             name, "--log-every", "0.5", *args], cwd=ROOT, stdout=self.out.open("a"),
            stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        return self.out.read_text()

    def children(self) -> dict | None:
        try:
            return json.loads((self.dir / "children.json").read_text())
        except (OSError, ValueError):
            return None

    def _rows(self) -> list[dict]:
        try:
            return list(csv.DictReader((self.dir / "progress.csv").open()))
        except OSError:
            return []

    def steps(self) -> int:
        """The global step counter as this run last logged it (-1: nothing logged yet)."""
        rows = self._rows()[self.old_rows:]
        return int(rows[-1]["env_steps"]) if rows else -1

    def wait(self, condition, timeout: float, what: str, running: bool = True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = condition()
            if value:
                return value
            if running and self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no {what} within {timeout} s (exit {self.proc.poll()}); "
                             f"output:\n{self.output()[-3000:]}")

    def all_pids(self) -> list[int]:
        """The supervisor, its children by name, and any other child (the resource tracker)."""
        info = self.children()
        sup = info["supervisor"]
        return [sup, *info["children"].values(), *_children_of(sup)]

    def kill_all(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)


def _children_of(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    """Running, not a zombie (a zombie's pid still answers kill(pid, 0))."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_killed_worker_and_learner_are_replaced_then_sigint_stops_everything(tmp_path):
    run = Run(tmp_path, "--algo", "ptf-a3c", "--task", "grid-gprime", "--workers", "2",
              "--total-steps", "10**9", "--learning-starts", "100",
              "--sources", *fake_sources(tmp_path))
    try:
        first = run.wait(lambda: run.steps() > 0 and run.children(), 120, "first steps")

        for name in ("worker-0", "option-learner"):
            old = run.children()["children"][name]
            os.kill(old, signal.SIGKILL)
            killed = time.monotonic()
            new = run.wait(lambda: (pid := run.children()["children"][name]) != old
                           and _alive(pid) and pid, 5, f"replacement of {name}")
            assert time.monotonic() - killed < 5
            before = run.steps()
            run.wait(lambda: run.steps() > before + 500, 60, f"steps after {name} was killed")
            assert _alive(new) and run.children()["restarts"][name] == 1

        # The replaced learner receives transitions and learns again (a multiprocessing.Queue
        # whose reader died inside get() would have starved it for good).
        def learning_again():
            log = run.output().split("option learner died", 1)[-1]
            return any(float(v.replace(",", "")) > 0
                       for v in re.findall(r"option upd/s ([\d,.]+)", log))
        run.wait(learning_again, 60, "option updates after the learner restart")

        pids = run.all_pids()
        assert len(pids) >= 4 and pids[0] == run.proc.pid != first["children"]["worker-0"]
        run.proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        assert run.proc.wait(10) == 130
        while any(_alive(p) for p in pids) and time.monotonic() - sent < 5:
            time.sleep(0.05)
        assert not [p for p in pids if _alive(p)] and time.monotonic() - sent < 5
    finally:
        run.kill_all()
    state, path = load_checkpoint(run.dir)
    assert path.name == "checkpoint.pt" and state["counters"]["env_steps"] >= before
    assert "option_network" in state
    assert not (run.dir / "children.json").exists()
    from tests.tb import scalars  # TensorBoard was flushed at the stop, restarts included
    tags = scalars(run.dir)
    assert max(s for s, _ in tags["charts/SPS"]) >= before
    assert max(v for _, v in tags["system/worker_restarts"]) == 2
    out = run.output()
    assert "worker-0 died (exit code -9)" in out and "its replay buffer is lost" in out
    assert "stopped by SIGINT" in out


def test_resume_after_kill_9_uses_the_last_complete_checkpoint_and_sigterm_gives_143(tmp_path):
    common = ("--total-steps", "10**9", "--checkpoint-every", "0.3")
    run = Run(tmp_path, "--algo", "a3c", "--task", "grid-G1", "--workers", "1", *common)
    try:
        def prev_steps():
            try:
                return load_checkpoint(run.dir / "checkpoint.pt.prev")[0]["counters"]["env_steps"]
            except ValueError:
                return 0
        run.wait(prev_steps, 120, "two checkpoints after the first steps")
        pids = run.all_pids()
        os.kill(run.proc.pid, signal.SIGKILL)  # the supervisor, with no chance to clean up
        run.proc.wait(10)
        # Its children see their parent gone and end by themselves: no orphans.
        run.wait(lambda: not any(_alive(p) for p in pids[1:]) or None, 10, "orphans' end", running=False)
    finally:
        run.kill_all()

    # The newest file is cut in the middle (as a crash during a non-atomic write would leave it).
    newest = run.dir / "checkpoint.pt"
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    prev_state, _ = load_checkpoint(run.dir / "checkpoint.pt.prev")
    prev_steps = prev_state["counters"]["env_steps"]
    rows_before = len(list(csv.DictReader((run.dir / "progress.csv").open())))

    resumed = Run(tmp_path, "--resume", str(run.dir), *common, name="run")
    try:
        resumed.wait(lambda: f"from checkpoint.pt.prev at env step {prev_steps:,}"
                     in resumed.output(), 120, "resume from .prev")
        resumed.wait(lambda: resumed.steps() > prev_steps + 1000, 60, "steps after resume")
        resumed.proc.send_signal(signal.SIGTERM)
        sent = time.monotonic()
        assert resumed.proc.wait(10) == 143
        assert time.monotonic() - sent < 5
    finally:
        resumed.kill_all()
    out = resumed.output()
    assert "skipping a checkpoint" in out and "not a readable checkpoint" in out
    state, path = load_checkpoint(run.dir)
    assert path.name == "checkpoint.pt" and state["counters"]["env_steps"] > prev_steps + 1000
    # The resumed run appends its progress rows, and they go on from the checkpoint. (Its clock
    # starts again at 0, but under load its first row can come later than the killed run's last.)
    rows = [int(r["env_steps"]) for r in csv.DictReader((run.dir / "progress.csv").open())]
    assert len(rows) > rows_before and all(steps >= prev_steps for steps in rows[rows_before:])
    assert not list(run.dir.glob("*.tmp"))


# --- in-process supervisor: crash loops, NaN, learner restarts ---------------------------------
def test_a_worker_that_keeps_crashing_stops_the_run_with_a_message(tmp_path, monkeypatch, capsys):
    import workers.supervisor as supervisor
    from tests.crashers import crash_at_once

    monkeypatch.setattr(supervisor, "MAX_RAPID_RESTARTS", 2)
    sup = supervisor.Supervisor(Config(algo="a3c", task="grid-G1", workers=1,
                                       logdir=str(tmp_path), run_name="run"), quiet=True)
    # The worker's code raises at once (a crasher that is cheap to start three times over).
    monkeypatch.setattr(sup, "start_children", lambda: (
        sup.children.append(supervisor.Child("worker-0", crash_at_once, (sup.ctx.metrics,))),
        sup._start(sup.children[0]), sup._write_children()))
    assert sup.run() == 1
    err = capsys.readouterr().err
    assert "worker-0 died 3 times in a row" in err and "RuntimeError: boom" in err
    assert len(err.strip().splitlines()) == 1
    assert all(not c.process.is_alive() and c.process.exitcode == 1 for c in sup.children)
    load_checkpoint(tmp_path / "run")  # a final checkpoint was written all the same


def test_a_learner_that_cannot_allocate_its_buffer_stops_the_run_with_its_reason(tmp_path,
                                                                                   monkeypatch,
                                                                                   capsys):
    import workers.option_learner as option_learner
    import workers.supervisor as supervisor
    from tests.crashers import learner_out_of_memory

    monkeypatch.setattr(supervisor, "MAX_RAPID_RESTARTS", 2)
    # The supervisor starts this in place of the learner; the worker is the real one.
    monkeypatch.setattr(option_learner, "run_option_learner", learner_out_of_memory)
    started = time.monotonic()
    code = supervisor.train(Config(algo="ptf-a3c", task="grid-gprime", workers=1,
                                   total_steps=10**9, logdir=str(tmp_path), run_name="run",
                                   sources=fake_sources(tmp_path)), quiet=True)
    assert code == 1 and time.monotonic() - started < 90
    err = capsys.readouterr().err
    line = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert len(line) == 1, err
    assert "option-learner died 3 times in a row" in line[0] and "stopping the run" in line[0]
    assert "MemoryError: Unable to allocate 395. GiB" in line[0]
    state, _ = load_checkpoint(tmp_path / "run")  # a final checkpoint all the same
    assert "option_network" in state


def test_nan_in_the_shared_parameters_stops_the_run_and_keeps_the_good_checkpoint(tmp_path,
                                                                                  capsys):
    from workers.supervisor import Supervisor

    sup = Supervisor(Config(algo="a3c", task="grid-G1", workers=1, total_steps=10**9,
                            logdir=str(tmp_path), run_name="run", checkpoint_every=0.3),
                     quiet=True)
    ckpt = tmp_path / "run" / "checkpoint.pt"

    def poison():
        deadline = time.monotonic() + 120
        while not (ckpt.exists() and sup.ctx.counters.get("env_steps") > 0):
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
        with torch.no_grad():
            next(sup.ctx.actor.parameters())[0, 0] = float("nan")

    threading.Thread(target=poison, daemon=True).start()
    assert sup.run() == 1
    err = capsys.readouterr().err
    assert "non-finite" in err and "at env step" in err and "last good checkpoint" in err
    state, path = load_checkpoint(tmp_path / "run")
    assert path.name == "checkpoint.pt"
    assert all(bool(torch.isfinite(v).all()) for v in state["actor"].values())


def test_checkpoint_refuses_non_finite_parameters_and_names_them(tmp_path):
    from workers.supervisor import Supervisor

    sup = Supervisor(Config(algo="a3c", task="grid-G1", workers=1, logdir=str(tmp_path),
                            run_name="run"), quiet=True)
    good = sup.checkpoint()
    before = good.read_bytes()
    with torch.no_grad():
        list(sup.ctx.critic.parameters())[-1].fill_(float("inf"))
    assert sup.checkpoint() is None
    assert "non-finite" in sup.fatal and "critic." in sup.fatal and "env step 0" in sup.fatal
    assert good.read_bytes() == before and sup.nonfinite
    sup.board.close()


class _DeadProcess:
    exitcode = -9
    pid = 1

    def is_alive(self):
        return False

    def join(self, timeout=None):
        pass


def test_a_dead_learner_is_restarted_after_its_half_publication_is_ended(tmp_path, monkeypatch):
    from workers.supervisor import MAX_RAPID_RESTARTS, Child, Supervisor

    sup = Supervisor(Config(algo="ptf-a3c", task="grid-gprime", workers=1, logdir=str(tmp_path),
                            run_name="run", sources=fake_sources(tmp_path)), quiet=True)
    started = []
    monkeypatch.setattr(sup, "_start", lambda c: (started.append(c.name),
                                                  setattr(c, "process", _DeadProcess())))
    learner = Child("option-learner", None, (), process=_DeadProcess(),
                    started_at=time.monotonic())
    sup.children = [learner]
    sup.ctx.option_store._seq.add_(1)  # it died inside publish
    sup._watch_children()
    assert started == ["option-learner"] and sup.ctx.option_store.version == 2
    assert int(sup.ctx.option_store._seq[0]) % 2 == 0 and sup.fatal is None
    assert json.loads((sup.run_dir / "children.json").read_text())["restarts"] == \
        {"option-learner": 1}
    for _ in range(MAX_RAPID_RESTARTS):  # it keeps dying right away: the run stops
        sup._watch_children()
    assert "option-learner died" in sup.fatal and "stopping the run" in sup.fatal
    sup.board.close()
