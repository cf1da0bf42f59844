"""What the supervisor does when the disk refuses a write (docs/RELIABILITY.md, "Failing disks").

A periodic checkpoint, ``policy.pt``, a snapshot, a ``progress.csv`` row or a TensorBoard point
that cannot be written (ENOSPC, EIO, ...) does not stop the run: it is one warning line on stderr
for each thing that fails, when it starts failing, and training goes on and the write is tried
again. Only a final checkpoint that cannot be written ends the run with an error (exit 1), as it
is the one write that nothing retries.
"""
from __future__ import annotations

import csv
import errno
import io
import os
import sys
import threading
import time
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter


def describe(e: OSError) -> str:
    """``ENOSPC: No space left on device`` (no traceback, no repr)."""
    if e.errno in errno.errorcode:
        return f"{errno.errorcode[e.errno]}: {e.strerror or 'error'}"
    return f"{type(e).__name__}: {e}"


class WriteFailures:
    """Per file (or kind of file): warn when it starts failing, say so when it works again."""

    def __init__(self, quiet: bool = False):
        self.quiet = quiet
        self.failing: dict[str, int] = {}  # what -> failed attempts in the current outage

    def failed(self, what: str, e: OSError, then: str) -> None:
        if what not in self.failing:  # a full disk stays full: one line, not one per attempt
            print(f"warning: could not write {what} ({describe(e)}); {then}", file=sys.stderr,
                  flush=True)
        self.failing[what] = self.failing.get(what, 0) + 1

    def worked(self, what: str) -> None:
        attempts = self.failing.pop(what, None)
        if attempts is not None and not self.quiet:
            print(f"{what}: written again after {attempts} failed attempt(s)", flush=True)


_KEPT = "training goes on; the rows are kept in memory and written once the disk takes them"


class CsvAppender:
    """``csv.writer``'s ``writerow`` for an append-only file on a disk that may fail.

    A row that cannot be written is kept and tried again with the next one; a partial write is
    cut off again, so the file only ever holds whole rows and a full disk loses none of them.
    """

    def __init__(self, path: Path, header, failures: WriteFailures):
        self.path, self.failures = Path(path), failures
        has_rows = self.path.exists() and self.path.stat().st_size > 0
        self.pending: list = [] if has_rows else [list(header)]
        self._write()

    def writerow(self, values) -> None:
        self.pending.append(list(values))
        self._write()

    def close(self) -> None:
        if self.pending:  # the disk never came back: say what is lost
            print(f"warning: {len(self.pending)} row(s) of {self.path} could not be written",
                  file=sys.stderr, flush=True)

    def _write(self) -> None:
        buf = io.StringIO()
        csv.writer(buf).writerows(self.pending)
        data = buf.getvalue().encode()
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        except OSError as e:
            self.failures.failed(self.path.name, e, _KEPT)
            return
        try:
            size = os.fstat(fd).st_size
            done = 0
            while done < len(data):
                done += os.write(fd, data[done:])
        except OSError as e:
            try:
                os.ftruncate(fd, size)
            except OSError:
                pass
            self.failures.failed(self.path.name, e, _KEPT)
            return
        finally:
            os.close(fd)
        self.pending = []
        self.failures.worked(self.path.name)


#: While TensorBoard's event file cannot be written, a fresh one is tried at most this often
#: (each try may leave a new, empty or cut-short, event file behind).
TB_RETRY_S = 30.0


class SafeSummaryWriter:
    """A SummaryWriter that outlives a failing disk.

    TensorBoard writes from a thread and raises that thread's OSError at the next call, after
    which the writer is dead. So a failure is one warning, the points are dropped (progress.csv
    keeps the rows), and every ``TB_RETRY_S`` a fresh event file is opened and flushed to see if
    the disk takes writes again.
    """

    WHAT = "TensorBoard events"

    def __init__(self, run_dir: Path, purge_step: int | None, failures: WriteFailures):
        self.run_dir, self.failures = run_dir, failures
        self._w: SummaryWriter | None = None
        self._retry_at = 0.0
        _silence_tensorboard_thread()
        self._open(purge_step)

    def _open(self, purge_step: int | None = None) -> None:
        self._retry_at = time.monotonic() + TB_RETRY_S
        try:
            self._w = SummaryWriter(str(self.run_dir), purge_step=purge_step)
            if self.WHAT in self.failures.failing:  # the thread's error shows only in a flush
                self._w.flush()
        except OSError as e:
            self._fail(e)
            return
        self.failures.worked(self.WHAT)

    def _fail(self, e: OSError) -> None:
        self.failures.failed(self.WHAT, e, f"training goes on; points are dropped and a new "
                             f"event file is tried every {TB_RETRY_S:.0f} s (progress.csv keeps "
                             f"every row)")
        broken, self._w = self._w, None
        if broken is not None:
            try:
                broken.close()
            except Exception:  # noqa: BLE001  (its thread is dead; there is nothing to save)
                pass

    def add_summary(self, summary) -> None:
        """A raw Summary proto (the HParams plugin's) into the current event file."""
        file_writer = self.__getattr__("_get_file_writer")()
        if file_writer is not None:
            try:
                file_writer.add_summary(summary)
            except OSError as e:
                self._fail(e)

    def __getattr__(self, name: str):
        def call(*args, **kwargs):
            if self._w is None and name != "close" and time.monotonic() >= self._retry_at:
                self._open()
            if self._w is None:
                return None
            try:
                return getattr(self._w, name)(*args, **kwargs)
            except OSError as e:
                self._fail(e)
                return None
        return call


def _silence_tensorboard_thread() -> None:
    """TensorBoard's writer thread dies with a traceback on a write error; SafeSummaryWriter
    reports the same error in one line at its next call, so that traceback is not printed."""
    default = threading.excepthook
    if getattr(default, "quiet_tensorboard", False):
        return

    def hook(args):
        if type(args.thread).__name__ == "_AsyncWriterThread" and \
                isinstance(args.exc_value, OSError):
            return
        default(args)

    hook.quiet_tensorboard = True
    threading.excepthook = hook
