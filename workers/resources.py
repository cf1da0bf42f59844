"""Does a run fit this machine? Checked before any child process starts (docs/RELIABILITY.md).

Two things are refused up front, each with one line: more processes than the cores can carry
(a thousand workers on 2 cores leave the machine unusable), and a replay buffer larger than the
memory available (its ring is committed only as it fills, so without this check such a run would
fail, or be killed by the kernel, long after its start).
"""
from __future__ import annotations

import os

import numpy as np

from a3c_ptf.config import Config

GIB = 1 << 30


def processes_needed(config: Config) -> int:
    """The run's busy child processes: its workers, and the option learner where there is one."""
    return config.workers + (1 if config.uses_options else 0)


def check_processes(config: Config, cores: int | None = None) -> None:
    """ValueError if the run needs more than ``--max-procs-per-core`` processes per CPU core."""
    limit_per_core = config.max_procs_per_core
    if not limit_per_core:
        return
    cores = cores or os.cpu_count() or 1
    needed = processes_needed(config)
    if needed > limit_per_core * cores:
        what = (f"{config.workers} workers + the option learner" if config.uses_options
                else f"{config.workers} workers")
        raise ValueError(f"the run needs {needed} processes ({what}) but this machine has "
                         f"{cores} CPU core{'s' if cores != 1 else ''}, and more than "
                         f"{limit_per_core:g} per core ({int(limit_per_core * cores)}) would "
                         f"swamp it; use fewer --workers, or raise --max-procs-per-core "
                         f"(0: no limit)")


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo, else free physical pages; None where neither is known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def replay_capacity(config: Config) -> int:
    """The capacity of the run's option replay buffer (Deep-CAPS has its own); 0 without one."""
    if not config.uses_options:
        return 0
    return config.caps_replay_capacity if config.algo == "caps" else config.replay_capacity


def memory_needed_bytes(config: Config, observation_space, action_space, n_options: int,
                        shared_bytes: int = 0) -> int:
    """The full replay buffer (:func:`workers.option_learner.replay_bytes`) plus ``shared_bytes``
    (the shared models and queues, which the supervisor knows)."""
    from workers.option_learner import replay_bytes

    capacity = replay_capacity(config)
    if not capacity:
        return shared_bytes
    obs_dim = int(np.prod(observation_space.shape))
    action_shape = tuple(action_space.shape)
    action_dtype = np.float32 if action_shape else np.int64  # as the learner stores them
    return shared_bytes + replay_bytes(capacity, obs_dim, action_shape, n_options, action_dtype)


def check_memory(needed: int, config: Config, available: int | None = None) -> None:
    """ValueError if ``needed`` bytes exceed the memory available (skipped where unknown)."""
    available = available_memory_bytes() if available is None else available
    if available is None or needed <= available:
        return
    flag = "--caps-replay-capacity" if config.algo == "caps" else "--replay-capacity"
    raise ValueError(f"the run needs {needed / GIB:.1f} GiB of memory (the option replay buffer "
                     f"of {replay_capacity(config):,} transitions and the shared models) but "
                     f"{available / GIB:.1f} GiB are available; lower {flag}")
