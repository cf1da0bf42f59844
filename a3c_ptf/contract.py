"""What the processes of a run say to each other: the counters' names, the messages and the seams
a worker calls (docs/DESIGN.md, "Processes"). Both backends (workers/, cluster/) use it.

The names are plain strings on the wire (queues, Ray calls, checkpoints' ``counters``), so
nothing persisted changes; a misspelt constant is an AttributeError at import, a misspelt
string a KeyError at its first use (:func:`check_counters`).
"""
from __future__ import annotations

from typing import Protocol, TypedDict

import numpy as np


class Counter:
    """The global counters (``SharedCounters``, the Ray parameter server), by name."""

    ENV_STEPS = "env_steps"
    EPISODES = "episodes"
    UPDATES = "updates"
    BATCHES_PUSHED = "batches_pushed"
    BATCHES_DROPPED = "batches_dropped"
    #: The finished-episode count when option learning started (-1: not yet), for ε.
    LEARNING_START_EPISODE = "learning_start_episode"
    OPTION_UPDATES = "option_updates"
    TRANSITIONS_RECEIVED = "transitions_received"


#: Every counter in storage order (a checkpoint's ``counters`` dict has these keys).
COUNTER_NAMES = (Counter.ENV_STEPS, Counter.EPISODES, Counter.UPDATES, Counter.BATCHES_PUSHED,
                 Counter.BATCHES_DROPPED, Counter.LEARNING_START_EPISODE, Counter.OPTION_UPDATES,
                 Counter.TRANSITIONS_RECEIVED)


def check_counters(names) -> None:
    """KeyError naming every name that is not a counter (a typo must not count silently)."""
    unknown = [n for n in names if n not in COUNTER_NAMES]
    if unknown:
        raise KeyError(f"unknown counter(s) {', '.join(map(repr, unknown))}; the counters are "
                       f"{', '.join(COUNTER_NAMES)}")


class Kind:
    """The ``"kind"`` of a message on the metrics channel (children → supervisor / driver)."""

    EPISODE = "episode"  # a worker's finished episode
    LOSSES = "losses"  # a worker's loss summary (means over its updates since the last one)
    ROW = "row"  # a rollout crossed a multiple of --log-every-steps: a progress row is due
    OPTION = "option"  # the option learner's summary
    FATAL = "fatal"  # stop the run (e.g. a non-finite loss)
    ERROR = "error"  # a child crashed (its exception, before it dies)


#: The per-episode statistics (docs/DESIGN.md, "Processes"): ``success`` absent where the env
#: does not say; ``switches`` and ``option_steps`` (steps each option was active) for PTF and
#: Deep-CAPS.
EpisodeReport = TypedDict("EpisodeReport", {
    "kind": str, "who": object, "discounted_return": float, "return": float, "length": int,
    "success": bool, "switches": int, "option_steps": list}, total=False)


class LossReport(TypedDict, total=False):
    """A worker's loss terms (workers/metrics.py LOSS_FIELDS), means since its last report."""

    kind: str
    who: object


class RowMark(TypedDict):
    """A progress row is due, labelled with the env steps right after the crossing rollout."""

    kind: str
    env_steps: int


class LearnerReport(TypedDict):
    """The option learner's summary (workers/metrics.py OPTION_FIELDS)."""

    kind: str
    q_loss: float | None
    termination_loss: float | None
    updates_per_s: float
    updates_per_transition: float
    queue_backlog: int
    buffer_size: int
    version: int


class FailureReport(TypedDict, total=False):
    """``fatal`` (ends the run) or ``error`` (a crash, with its traceback)."""

    kind: str
    who: str
    error: str
    traceback: str


#: One rollout's transitions for the option learner, a tuple of per-step numpy arrays in this
#: order (Alg. 1 l. 11, a3c_ptf/call_and_return.py ``transition_batch``): name, dtype (None: the
#: action space's, int64 discrete / float32 continuous) and shape (T steps, D observation
#: dims, A action dims, K options; discrete actions have shape (T,)).
TRANSITION_FIELDS = (("obs", np.float32, ("T", "D")),
                     ("actions", None, ("T", "A")),
                     ("rewards", np.float32, ("T",)),
                     ("next_obs", np.float32, ("T", "D")),
                     ("terminated", np.float32, ("T",)),
                     ("options", np.int64, ("T",)),
                     ("masks", np.float32, ("T", "K")))


class Seams(Protocol):
    """All a worker may touch of the run (workers/seams.py local, cluster/seams.py Ray)."""

    def pull_parameters(self, actor, critic) -> None:
        """Alg. 1 l. 4: the local actor and critic ← the global ones."""

    def push_gradients(self, actor, critic) -> None:
        """Alg. 1 l. 22: this update's local gradients onto the global parameters."""

    def push_transitions(self, batch: tuple, **counts: int) -> bool:
        """A rollout's :data:`TRANSITION_FIELDS` to the option learner; False: dropped.
        ``counts``: other counters to add with the push's own (as :meth:`add_counters`)."""

    def option_version(self) -> int:
        """The newest option-network version this worker can pull."""

    def pull_option_network(self, net) -> int:
        """Copy the learner's option network into ``net``; returns its version."""

    def counter(self, name: str) -> int:
        """One global :class:`Counter`."""

    def add_counters(self, **amounts: int) -> None:
        """Add to global :class:`Counter` s (once per rollout)."""

    def send(self, message: dict) -> None:
        """A message of a :class:`Kind` to the supervisor / driver."""

    def should_stop(self) -> bool:
        """The run is over (a stop, the budget spent, the supervisor gone)."""

    def request_stop(self) -> None:
        """End the run (everyone stops)."""
