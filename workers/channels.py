"""Channels between the supervisor and its children that a killed process cannot wedge.

``multiprocessing.Queue`` and ``Event`` hold cross-process locks (the queue's reader lock while a
``get`` waits, its writer lock while a feeder thread writes to the pipe, the event's condition
lock in ``is_set``) and a queue message larger than a pipe buffer is written in pieces. A child
SIGKILLed at the wrong moment leaves a lock held forever or half a message in the pipe, and every
other process then blocks or reads garbage: seen here, a restarted option learner that never
received another transition because its predecessor died inside ``get(timeout=...)``.

So the run's channels are plain shared memory with one writer per word:
- :class:`LaneQueue`: one byte ring ("lane") per producing process, found by the process's name;
  the producer alone moves its lane's head, the single consumer alone moves the tails. A message
  becomes visible only when its head moves, after its bytes are written, so a producer killed
  mid-write leaves nothing behind, and a consumer killed mid-read leaves the message in place.
  A tuple of plain numpy arrays (a rollout's transitions, once per rollout) is laid into the
  lane as raw bytes behind a small header, not pickled: pickling the arrays cost the worker
  more than the rest of the push together, and the learner as much again to unpickle.
  It has the ``put_nowait`` / ``put`` / ``get`` / ``get_nowait`` / ``qsize`` subset of
  ``multiprocessing.Queue`` that the workers and the learner use, with ``queue.Full`` /
  ``queue.Empty``.
- :class:`StopFlag`: ``multiprocessing.Event``'s ``set`` / ``is_set`` / ``wait`` / ``clear`` on
  one shared byte.
Ordering relies on stores becoming visible in program order (x86-64's TSO), as the
``ParameterStore`` seqlock does.
"""
from __future__ import annotations

import math
import multiprocessing
import pickle
import queue
import time
from collections.abc import Sequence

import numpy as np
import torch

#: Bytes of the length word in front of every message; a length of -1 means "wrap to the start".
HEADER = 8
#: How long ``put`` (without ``block=False``) waits for room before raising ``queue.Full``: a
#: consumer that has not read for this long is gone or hung, and a child must not hang with it.
PUT_WAIT_S = 10.0
HEAD, HEAD_MSGS, TAIL, TAIL_MSGS = range(4)
#: The first word of a raw-arrays message (a pickle's first byte is 0x80, never this one's 'N').
RAW_MAGIC = int.from_bytes(b"NPARRAY1", "little")
#: The dtypes a raw-arrays message carries, by their index in its header; others are pickled.
RAW_DTYPES = tuple(np.dtype(t) for t in (np.float32, np.float64, np.int64, np.int32, np.bool_,
                                         np.uint8))
_RAW_CODE = {d: i for i, d in enumerate(RAW_DTYPES)}


def _round8(n: int) -> int:
    return (n + 7) // 8 * 8


def _raw_layout(obj) -> tuple | None:
    """(header words, arrays, payload bytes) of a tuple of plain numpy arrays, else None.

    The header: RAW_MAGIC, the count, then per array its dtype's index, ndim and shape, as
    int64 words; each array's bytes follow, from an 8-aligned offset."""
    if type(obj) is not tuple or not obj:
        return None
    words = [RAW_MAGIC, len(obj)]
    length = 0
    for a in obj:  # (once per rollout: _round8 inlined)
        code = _RAW_CODE.get(a.dtype) if type(a) is np.ndarray else None
        if code is None:
            return None
        words += (code, a.ndim, *a.shape)
        length += (a.nbytes + 7) & -8
    header = np.array(words, np.int64)
    return header, obj, header.nbytes + length


def _write_raw(ring: np.ndarray, at: int, header: np.ndarray, arrays: tuple) -> None:
    # Byte copies through memoryviews: a third of numpy's view-reshape-copyto per array.
    out = memoryview(ring)
    for a in (header, *arrays):
        n = a.nbytes
        if n:
            out[at:at + n] = np.ascontiguousarray(a).data.cast("B")
        at += (n + 7) & -8


def _read_raw(ring: np.ndarray, words: np.ndarray, at: int) -> tuple:
    """The arrays of a raw message at byte ``at`` of a lane, copied out of the ring."""
    w = at // 8
    count = int(words[w + 1])
    w += 2
    metas = []
    for _ in range(count):
        code, ndim = int(words[w]), int(words[w + 1])
        metas.append((RAW_DTYPES[code], tuple(words[w + 2:w + 2 + ndim].tolist())))
        w += 2 + ndim
    at = 8 * w
    out = []
    for dtype, shape in metas:
        n = dtype.itemsize * math.prod(shape)
        out.append(ring[at:at + n].view(dtype).reshape(shape).copy())
        at += _round8(n)
    return tuple(out)


class LaneQueue:
    """A many-producer, one-consumer message queue in shared memory, safe against SIGKILL.

    ``lanes`` names the processes allowed to ``put`` (``multiprocessing.current_process().name``);
    each gets ``lane_bytes`` of ring and at most ``max_messages`` unread messages (None: no limit
    but the bytes). Messages are pickled; the queue carries data between this run's own processes.
    """

    def __init__(self, lanes: Sequence[str], lane_bytes: int = 1 << 20,
                 max_messages: int | None = None):
        if len(set(lanes)) != len(lanes) or not lanes:
            raise ValueError(f"LaneQueue needs distinct lane names (got {list(lanes)})")
        self.names = list(lanes)
        self.lane_bytes = max(_round8(int(lane_bytes)), 4 * HEADER)
        self.max_messages = max_messages
        self._data = torch.zeros((len(self.names), self.lane_bytes), dtype=torch.uint8)
        self._data.share_memory_()
        # Per lane [head bytes, head messages, tail bytes, tail messages], all monotonic: the head
        # pair is written by the lane's producer only, the tail pair by the consumer only.
        self._pos = torch.zeros((len(self.names), 4), dtype=torch.int64).share_memory_()
        self._bind()

    def _bind(self) -> None:
        self._bytes = self._data.numpy()
        self._words = self._bytes.view(np.int64)  # the length headers, 8-byte aligned
        self._p = self._pos.numpy()
        self._lane_of = {n: i for i, n in enumerate(self.names)}
        self._next = 0  # round-robin start of the consumer, so no lane starves the others
        self._my_lane: int | None = None
        self._my_name: str | None = None

    def __getstate__(self):  # the tensors travel as shared-memory handles (torch's reductions)
        return {"names": self.names, "lane_bytes": self.lane_bytes,
                "max_messages": self.max_messages, "data": self._data, "pos": self._pos}

    def __setstate__(self, state) -> None:
        self.names, self.lane_bytes = state["names"], state["lane_bytes"]
        self.max_messages = state["max_messages"]
        self._data, self._pos = state["data"], state["pos"]
        self._bind()

    # --- producer side ------------------------------------------------------------------
    def _lane(self) -> int:
        name = multiprocessing.current_process().name
        if name != self._my_name:
            if name not in self._lane_of:
                raise ValueError(f"process {name!r} has no lane in this queue "
                                 f"(lanes: {', '.join(self.names)})")
            self._my_name, self._my_lane = name, self._lane_of[name]
        return self._my_lane

    def put_nowait(self, obj) -> None:
        """Append ``obj`` to this process's lane; ``queue.Full`` if the lane has no room."""
        raw = _raw_layout(obj)
        if raw is None:
            payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
            length = len(payload)
        else:
            length = raw[2]
        need = HEADER + _round8(length)
        size = self.lane_bytes
        if need > size:
            raise ValueError(f"a {length}-byte message does not fit a {size}-byte lane")
        lane = self._lane()
        p = self._p[lane]
        head, msgs, tail, tail_msgs = int(p[HEAD]), int(p[HEAD_MSGS]), int(p[TAIL]), \
            int(p[TAIL_MSGS])
        if self.max_messages is not None and msgs - tail_msgs >= self.max_messages:
            raise queue.Full
        offset = head % size
        skip = size - offset if offset + need > size else 0  # never split a message at the end
        if head - tail + skip + need > size:
            raise queue.Full
        if skip:
            self._words[lane, offset // 8] = -1
            offset = 0
        if raw is None:
            self._bytes[lane, offset + HEADER:offset + HEADER + length] = \
                np.frombuffer(payload, np.uint8)
        else:
            _write_raw(self._bytes[lane], offset + HEADER, raw[0], raw[1])
        self._words[lane, offset // 8] = length
        p[HEAD] = head + skip + need  # the publication: only now can the consumer see it
        p[HEAD_MSGS] = msgs + 1

    def put(self, obj, block: bool = True, timeout: float | None = None) -> None:
        """Like ``put_nowait``, but wait for room (``timeout`` None means :data:`PUT_WAIT_S`)."""
        deadline = time.monotonic() + (PUT_WAIT_S if timeout is None else timeout)
        pause = 1e-4
        while True:
            try:
                return self.put_nowait(obj)
            except queue.Full:
                if not block or time.monotonic() >= deadline:
                    raise
            time.sleep(pause)
            pause = min(2 * pause, 0.01)

    # --- consumer side (one process at a time) ------------------------------------------
    def get_nowait(self):
        """The oldest message of the next non-empty lane; ``queue.Empty`` if there is none."""
        n, size = len(self.names), self.lane_bytes
        for k in range(n):
            lane = (self._next + k) % n
            p = self._p[lane]
            while True:
                tail, head = int(p[TAIL]), int(p[HEAD])
                if tail >= head:
                    break
                offset = tail % size
                length = int(self._words[lane, offset // 8])
                if length < 0:  # the producer wrapped here
                    p[TAIL] = tail + size - offset
                    continue
                start = offset + HEADER
                if self._words[lane, start // 8] == RAW_MAGIC:
                    obj = _read_raw(self._bytes[lane], self._words[lane], start)
                else:
                    obj = pickle.loads(self._bytes[lane, start:start + length].tobytes())
                p[TAIL] = tail + HEADER + _round8(length)  # consumed only after the copy
                p[TAIL_MSGS] = int(p[TAIL_MSGS]) + 1
                self._next = lane + 1
                return obj
        raise queue.Empty

    def get(self, block: bool = True, timeout: float | None = None):
        """Wait (polling, at most ``timeout`` seconds) for a message."""
        deadline = None if timeout is None else time.monotonic() + timeout
        pause = 1e-4
        while True:
            try:
                return self.get_nowait()
            except queue.Empty:
                if not block or (deadline is not None and time.monotonic() >= deadline):
                    raise
            remaining = 0.005 if deadline is None else deadline - time.monotonic()
            time.sleep(max(0.0, min(pause, remaining)))
            pause = min(2 * pause, 0.002)

    # --- both ----------------------------------------------------------------------------
    def qsize(self) -> int:
        """Unread messages over all lanes (exact when nobody is writing)."""
        counts = self._p[:, HEAD_MSGS] - self._p[:, TAIL_MSGS]
        return int(np.maximum(counts, 0).sum())  # a process killed between two stores: ≥ 0

    def empty(self) -> bool:
        return bool((self._p[:, TAIL] >= self._p[:, HEAD]).all())

    # ``multiprocessing.Queue`` compatibility: there is no feeder thread to close or join.
    def close(self) -> None:
        pass

    def join_thread(self) -> None:
        pass

    def cancel_join_thread(self) -> None:
        pass


class StopFlag:
    """``multiprocessing.Event`` without its lock: one shared byte, set by anyone, read by all."""

    def __init__(self):
        self._flag = torch.zeros(1, dtype=torch.uint8).share_memory_()
        self._view = self._flag.numpy()

    def __getstate__(self):
        return {"flag": self._flag}

    def __setstate__(self, state) -> None:
        self._flag = state["flag"]
        self._view = self._flag.numpy()

    def set(self) -> None:
        self._view[0] = 1

    def clear(self) -> None:
        self._view[0] = 0

    def is_set(self) -> bool:
        return bool(self._view[0])

    def wait(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True


def transition_lane_bytes(rows: int, obs_dim: int, action_dim: int, n_options: int,
                          messages: int, total_cap: int, lanes: int) -> int:
    """Ring bytes per lane to hold ``messages`` batches of ``rows`` transitions, within caps."""
    row = 4 * 2 * obs_dim + 8 * max(action_dim, 1) + 4 + 4 + 8 + 4 * n_options
    batch = HEADER + _round8(rows * row + 1024)  # + pickle's framing of seven arrays
    want = messages * batch
    cap = max(total_cap // max(lanes, 1), 4 * batch)  # a lane always holds a few batches
    return int(min(max(want, 1 << 20), cap))


def release_orphaned_lock(lock, wait_s: float = 2.0) -> bool:
    """Free a ``multiprocessing`` (R)Lock that a killed process died holding; True if it did.

    A lock the living hold is never held for ``wait_s`` (every critical section here is
    microseconds), so failing to take it that long means its holder is dead. A recursive lock
    cannot be released by another process through its own handle, so a second, plain-semaphore
    handle on the same POSIX semaphore posts it once.
    """
    if lock.acquire(timeout=wait_s):
        lock.release()
        return False
    from _multiprocessing import SemLock

    semlock = lock._semlock
    handle = SemLock._rebuild(semlock.handle, 1, 1, semlock.name)  # kind 1: SEMAPHORE
    handle.release()
    return True

