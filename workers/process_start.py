"""How a local run's children start: the forkserver, its preload, and when it starts.

Kept free of torch so that ``launch.py`` can start the server before it imports torch itself:
the server's imports (torch and the children's modules, and numba's JIT for a run that
compiles) then run on the other CPU while the launcher imports torch and the supervisor sets
the run up, and the first child forks as soon as they are done.
"""
from __future__ import annotations

import multiprocessing as mp
import multiprocessing.forkserver as forkserver
import os
import signal

#: Per algorithm: the module of its workers, their class and their process entry point.
WORKERS = {"a3c": ("workers.a3c_worker", "A3CWorker", "run_a3c_worker"),
           "ptf-a3c": ("workers.a3c_worker", "A3CWorker", "run_a3c_worker"),
           "ppo": ("workers.ppo_worker", "PPOWorker", "run_ppo_worker"),
           "ptf-ppo": ("workers.ppo_worker", "PPOWorker", "run_ppo_worker"),
           "caps": ("workers.caps", "CapsWorker", "run_caps")}


def start_context(compiles: bool = False):
    """The multiprocessing context the children start in: forkserver where the OS has it, the
    server preloaded with the children's modules (and, where the children run compiled code,
    ``compiles``, with numba's JIT set up: workers/jit_warmup.py), else spawn.

    A spawned child imports torch on its own (~1 s of CPU); a run's children all do it at once,
    so on a small machine they wait for each other before the first env step (a PTF-A3C run with
    2 workers: 3 children on 2 cores). Forked from the server, a child starts with everything
    imported. The server runs no torch op before it forks (no thread pools to inherit) and,
    like spawn, shares the tensors through file descriptors.
    """
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["workers.jit_warmup"] * compiles + [
        "workers.option_learner", *sorted({module for module, _, _ in WORKERS.values()})])
    return ctx


def start_server(ctx) -> None:
    """Start ``ctx``'s forkserver now, where it is one and is not running yet (else the first
    child starts it), with SIGINT blocked in it as in the children (workers/supervisor.py
    ``Supervisor._start``): its preload takes 1–2 s of the other CPU while this process goes
    on."""
    if ctx.get_start_method() != "forkserver":
        return
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        forkserver.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def stop_server() -> None:
    """Stop a forkserver that :func:`start_server` started for a run refused before its first
    child (a replay buffer too big for the memory, a source that does not fit, ...).

    Its preload would run on for up to 2 s after this process exits, holding this process's
    stdout and stderr open, so whoever reads them (a pipe, ``| tee``, a test) would wait for it.
    The server holds no state yet, so it is killed outright."""
    server = forkserver._forkserver  # multiprocessing keeps one per process
    pid = server._forkserver_pid
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    server._stop()
