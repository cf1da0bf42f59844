"""A disk that refuses writes (ENOSPC, EIO) under a live run: warnings, not a dead supervisor;
the files on disk stay whole and loadable; --resume goes on from the last good state
(docs/RELIABILITY.md, "Failing disks")."""
from __future__ import annotations

import csv
import errno
import os
import threading
import time
from pathlib import Path

import pytest
import torch
from tensorboard.summary.writer import record_writer

import a3c_ptf.checkpoint as checkpoint
import workers.disk as disk
from a3c_ptf.checkpoint import load_checkpoint
from a3c_ptf.config import Config
from a3c_ptf.sources import load_source
from tests.tb import scalars
from workers.metrics import CSV_FIELDS


class FailingDisk:
    """Makes writes of chosen files fail, as a full or failing disk would.

    Kinds: ``checkpoint.pt`` and ``policy.pt`` (half the bytes reach the temp file, then the
    error), ``progress.csv`` (half of the bytes reach the file, then the error) and ``events``
    (TensorBoard's record writer). ``attempts[kind]`` counts the refused writes.
    """

    def __init__(self, monkeypatch):
        self.failing: dict[str, int] = {}  # kind -> errno
        self.attempts: dict[str, int] = {}
        real_save, real_write = torch.save, os.write
        real_record = record_writer.RecordWriter.write

        def refuse(kind: str):
            self.attempts[kind] = self.attempts.get(kind, 0) + 1
            code = self.failing[kind]
            raise OSError(code, os.strerror(code))

        def save(obj, f, *args, **kwargs):
            name = Path(os.readlink(f"/proc/self/fd/{f.fileno()}")).name
            kind = next((k for k in self.failing if name.startswith(k + ".")), None)
            if kind is None:
                return real_save(obj, f, *args, **kwargs)
            f.write(b"PK\x03\x04" + b"\0" * 1000)  # the start of a zip, never its end
            refuse(kind)

        def is_progress(fd) -> bool:
            try:
                return os.readlink(f"/proc/self/fd/{fd}").endswith("progress.csv")
            except OSError:
                return False

        def write(fd, data):
            if "progress.csv" in self.failing and is_progress(fd):
                real_write(fd, bytes(data[: max(len(data) // 2, 1)]))
                refuse("progress.csv")
            return real_write(fd, data)

        def record(writer, data):
            if "events" in self.failing:
                refuse("events")
            return real_record(writer, data)

        monkeypatch.setattr(checkpoint.torch, "save", save)
        monkeypatch.setattr(disk.os, "write", write)
        monkeypatch.setattr(record_writer.RecordWriter, "write", record)
        monkeypatch.setattr(disk, "TB_RETRY_S", 0.3)

    def fail(self, **kinds: int) -> None:
        self.attempts.clear()
        self.failing = {k.replace("_", "."): v for k, v in kinds.items()}

    def heal(self) -> None:
        self.failing = {}


def _wait(what: str, condition, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def _whole_rows(path: Path) -> list[list[str]]:
    """The rows of progress.csv, asserting each one is whole (a header once, then numbers)."""
    rows = _rows(path)
    assert rows[0][:len(CSV_FIELDS)] == list(CSV_FIELDS) and path.read_bytes().endswith(b"\n")
    assert all(len(r) == len(rows[0]) and r[0].isdigit() for r in rows[1:]), rows
    return rows[1:]


def _no_temp_files(run_dir: Path, of: str = "") -> bool:
    """No temp file (of the files whose names start with ``of``) is left in the run folder.

    During an outage of one file the others are still written, each through its own temp file,
    so a check taken then names the file whose writes fail. A refused write in flight has its temp
    file for a moment before it removes it (seen on a loaded machine), so a temp file counts as
    left only if it is still there a second later."""
    def temps():
        return {p for p in run_dir.rglob("*") if p.name.endswith(".tmp") and p.name.startswith(of)}

    first = temps()
    if first:
        time.sleep(1.0)
    return not (first & temps())


def _resume(run_dir: Path):
    """What ``launch.py --resume RUN_DIR`` builds (the saved config), without starting it."""
    from workers.supervisor import Supervisor

    return Supervisor(Config.from_dict(load_checkpoint(run_dir)[0]["config"]),
                      resume=str(run_dir), quiet=True)


def _steps(path: Path) -> int:
    return load_checkpoint(path)[0]["counters"]["env_steps"]


def test_a_failing_disk_mid_run_is_one_warning_per_file_and_the_run_goes_on(
        tmp_path, monkeypatch, capsys):
    from workers.supervisor import Supervisor

    failing = FailingDisk(monkeypatch)
    sup = Supervisor(Config(algo="a3c", task="grid-G1", workers=1, total_steps=10**9, seed=3,
                            logdir=str(tmp_path), run_name="run", checkpoint_every=0.3,
                            log_every=0.2), quiet=True)
    run_dir = sup.run_dir
    ckpt, policy, progress = (run_dir / n for n in ("checkpoint.pt", "policy.pt", "progress.csv"))
    seen, problems = {}, []

    def during_outage(kinds, times=2):
        _wait(f"{times} refused writes of each of {kinds}",
              lambda: all(failing.attempts.get(k, 0) >= times for k in kinds), 60)

    def orchestrate():
        try:
            _wait("a first checkpoint after some steps", lambda: ckpt.exists() and policy.exists()
                  and _steps(ckpt) > 0)
            # 1. policy.pt, progress.csv and TensorBoard fail; checkpoints still work.
            seen["a_start"] = sup.ctx.counters.get("env_steps")
            failing.fail(policy_pt=errno.EIO, progress_csv=errno.ENOSPC, events=errno.EIO)
            # A policy.pt write already past its open() when the disk failed may still land:
            # the file is compared from the first refused write on.
            during_outage(["policy.pt"], times=1)
            policy_before = policy.read_bytes()
            during_outage(["policy.pt", "progress.csv", "events"], times=3)
            seen["a_end"] = sup.ctx.counters.get("env_steps")
            if policy.read_bytes() != policy_before:
                problems.append("policy.pt changed during its outage")
            if not _no_temp_files(run_dir, "policy.pt"):
                problems.append("a temp file of policy.pt was left during its outage")
            load_source(policy)
            _whole_rows(progress)
            # 2. Those heal; now the checkpoint itself cannot be written.
            failing.fail(checkpoint_pt=errno.ENOSPC)
            during_outage(["checkpoint.pt"], times=1)  # as for policy.pt above
            ckpt_before = ckpt.read_bytes()
            during_outage(["checkpoint.pt"], times=3)
            if ckpt.read_bytes() != ckpt_before:
                problems.append("checkpoint.pt changed during its outage")
            if not _no_temp_files(run_dir, "checkpoint.pt"):
                problems.append("a temp file of checkpoint.pt was left during its outage")
            seen["b_good"] = _steps(ckpt)
            seen["b_end"] = sup.ctx.counters.get("env_steps")
            # 3. All well again: a newer checkpoint appears, then the run is stopped.
            failing.heal()
            _wait("a checkpoint after the outage", lambda: _steps(ckpt) > seen["b_end"])
        except BaseException as e:  # noqa: BLE001  (reported by the test, not this thread)
            problems.append(f"{type(e).__name__}: {e}")
        finally:
            sup.ctx.stop.set()

    threading.Thread(target=orchestrate, daemon=True).start()
    assert sup.run() == 0
    err = capsys.readouterr().err
    assert not problems, problems
    lines = err.strip().splitlines()
    assert "Traceback" not in err and len(lines) == 4, lines
    assert all(ln.startswith("warning: could not write ") for ln in lines), lines
    for what, why in (("policy.pt", "EIO"), ("progress.csv", "ENOSPC"),
                      ("TensorBoard events", "EIO"), ("checkpoint.pt", "ENOSPC")):
        assert sum(what in ln and why in ln for ln in lines) == 1, (what, lines)
    assert _no_temp_files(run_dir)
    rows = _whole_rows(progress)
    steps = [int(r[0]) for r in rows]
    assert steps == sorted(steps)
    # The rows of the outage were kept and written after it.
    assert any(seen["a_start"] <= s <= seen["a_end"] for s in steps), (seen, steps)
    assert max(scalars(run_dir)["charts/SPS"])[0] > seen["a_end"]  # TensorBoard came back
    final = _steps(ckpt)
    assert final > seen["b_end"] >= seen["b_good"]
    load_source(policy)

    resumed = _resume(run_dir)
    try:
        assert resumed.ctx.counters.get("env_steps") == final
    finally:
        resumed.board.close()


def test_a_final_checkpoint_that_cannot_be_written_is_one_line_and_resume_uses_the_last(
        tmp_path, monkeypatch, capsys):
    from workers.supervisor import Supervisor

    failing = FailingDisk(monkeypatch)
    sup = Supervisor(Config(algo="a3c", task="grid-G1", workers=1, logdir=str(tmp_path),
                            run_name="run"), quiet=True)
    monkeypatch.setattr(sup, "start_children", lambda: None)  # the supervisor alone suffices
    sup.ctx.counters.load({"env_steps": 1234})
    good = sup.checkpoint()
    before = good.read_bytes()
    sup.ctx.counters.load({"env_steps": 5678})
    failing.fail(checkpoint_pt=errno.ENOSPC)
    threading.Timer(0.3, sup.ctx.stop.set).start()
    assert sup.run() == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: the final checkpoint failed"), err
    assert "No space left on device" in err[0] and "last good checkpoint is in" in err[0]
    assert failing.attempts["checkpoint.pt"] == 1
    assert good.read_bytes() == before and _no_temp_files(sup.run_dir)
    failing.heal()
    resumed = _resume(sup.run_dir)
    try:
        assert resumed.ctx.counters.get("env_steps") == 1234
    finally:
        resumed.board.close()


def test_progress_csv_keeps_whole_rows_through_a_full_disk(tmp_path, monkeypatch, capsys):
    failing = FailingDisk(monkeypatch)
    failures = disk.WriteFailures()
    path = tmp_path / "progress.csv"
    out = disk.CsvAppender(path, CSV_FIELDS, failures)
    out.writerow([1] + [""] * (len(CSV_FIELDS) - 1))
    failing.fail(progress_csv=errno.ENOSPC)
    for step in (2, 3, 4):
        out.writerow([step] + ["0.5"] * (len(CSV_FIELDS) - 1))
        assert [r[0] for r in _whole_rows(path)] == ["1"]  # the half rows were cut off again
    failing.heal()
    out.writerow([5] + [""] * (len(CSV_FIELDS) - 1))
    assert [r[0] for r in _whole_rows(path)] == ["1", "2", "3", "4", "5"]
    captured = capsys.readouterr()
    assert captured.err.count("warning: could not write progress.csv (ENOSPC") == 1
    assert "progress.csv: written again after 3 failed attempt(s)" in captured.out
    failing.fail(progress_csv=errno.EIO)
    out.writerow([6] + [""] * (len(CSV_FIELDS) - 1))
    out.close()  # what could not be written is said, not silently dropped
    err = capsys.readouterr().err
    assert "EIO" in err and "1 row(s) of" in err and "could not be written" in err


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO])
def test_save_atomic_names_the_final_file_and_leaves_no_temp(tmp_path, monkeypatch, code):
    failing = FailingDisk(monkeypatch)
    path = tmp_path / "checkpoint.pt"
    checkpoint.save_atomic({"a": torch.zeros(2)}, path, keep_previous=True)
    before = path.read_bytes()
    failing.fail(checkpoint_pt=code)
    with pytest.raises(OSError) as e:
        checkpoint.save_atomic({"a": torch.ones(2)}, path, keep_previous=True)
    assert e.value.errno == code and e.value.filename == str(path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "checkpoint.pt"]
