"""What every child process is handed, and how it builds its env and models.

The supervisor builds one :class:`RunContext` before any child starts; children receive it
through ``torch.multiprocessing`` (spawn), so every tensor in it is the same shared memory in
every process. Components talk only through these shared tensors and small queue messages.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401  (registers the ptf/ ids)
from a3c_ptf.config import Config
from a3c_ptf.contract import COUNTER_NAMES, Counter
from a3c_ptf.networks import Actor, Critic, build_models  # noqa: F401  (callers import it here)
from envs.tasks import DEFAULT_TARGET, SOURCE_TASKS, get_task

DOMAINS = tuple(DEFAULT_TARGET)
#: The rewards each domain's env offers (``reward=``); "paper" is the paper's text.
TASK_REWARDS = {"grid": ("paper",), "pinball": ("paper", "sparse"),
                "reacher": ("paper", "dense_steps")}


def resolve_task(config: Config) -> tuple[str, str | None]:
    """``(label, task name or None)``: the named task the run trains on, or a plain Gym id."""
    if config.task is not None:
        task = get_task(config.task)
        if config.env is not None and config.env != task.domain:
            raise ValueError(f"--task {config.task} belongs to --env {task.domain}, "
                             f"not {config.env}")
        return task.name, task.name
    env = config.env or "pinball"
    if env in DOMAINS:
        return DEFAULT_TARGET[env], DEFAULT_TARGET[env]
    return env, None


def domain_of(config: Config) -> str | None:
    """grid / pinball / reacher for a named task, None for a plain Gymnasium id."""
    _, task = resolve_task(config)
    return get_task(task).domain if task else None


def _parse_goal(text: str) -> tuple:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 2:
        raise ValueError(f"--goal must be two numbers 'x,y' (got {text!r})")
    if all(v.is_integer() for v in values) and "." not in text:
        return tuple(int(v) for v in values)
    return tuple(values)


def make_env(config: Config, render_mode: str | None = None) -> gym.Env:
    """Build the run's env: a named task (with ``--goal`` override) or a Gymnasium id."""
    _, task = resolve_task(config)
    kwargs = parse_env_kwargs(config.env_kwargs)
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if task is not None:
        if config.goal is not None:
            kwargs["goal"] = _parse_goal(config.goal)
        domain = get_task(task).domain
        if config.reward is not None:
            allowed = TASK_REWARDS.get(domain, ("paper",))
            if config.reward not in allowed:
                raise ValueError(f"--reward {config.reward!r} is not a {domain} reward; allowed: "
                                 f"{', '.join(allowed)}")
            if config.reward != "paper":
                kwargs["reward"] = config.reward
        with _unknown_kwargs(task):
            return get_task(task).make(**kwargs)
    if config.goal is not None:
        raise ValueError("--goal applies to the named tasks only")
    if config.reward is not None:
        raise ValueError("--reward applies to the named tasks only")
    try:
        with _unknown_kwargs(config.env):
            env = gym.make(config.env, **kwargs)
    except gym.error.Error as e:
        raise ValueError(f"--env {config.env!r} is neither a domain ({', '.join(DOMAINS)}) nor a "
                         f"Gymnasium id ({type(e).__name__}: {e})") from None
    check_spaces(env)
    return env


def parse_env_kwargs(text: str | None) -> dict:
    """``--env-kwargs`` as a dict: a JSON object, or ValueError saying what is wrong."""
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--env-kwargs is not valid JSON ({e.msg} at character {e.pos}); give "
                         f"an object such as '{{\"g\": 5.0}}'") from None
    if not isinstance(value, dict):
        raise ValueError(f"--env-kwargs must be a JSON object such as '{{\"g\": 5.0}}' "
                         f"(got {type(value).__name__})")
    return value


@contextlib.contextmanager
def _unknown_kwargs(what: str):
    """An env constructor's TypeError about its arguments as one line naming the env."""
    try:
        yield
    except TypeError as e:
        if "argument" not in str(e):
            raise
        # Gymnasium appends every kwarg to the constructor's message; the first clause says it.
        raise ValueError(f"--env-kwargs do not fit {what}: "
                         f"{str(e).split(' was raised from')[0]}") from None


def check_spaces(env: gym.Env) -> None:
    """Only flat Box observations and Box/Discrete actions are supported."""
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, gym.spaces.Box):
        raise ValueError(f"the env's observation space must be a Box (got {type(obs).__name__})")
    if not isinstance(act, (gym.spaces.Box, gym.spaces.Discrete)):
        raise ValueError(f"the env's action space must be Box or Discrete "
                         f"(got {type(act).__name__})")
    if isinstance(act, gym.spaces.Box) and len(act.shape) != 1:
        raise ValueError(f"a Box action space must be 1-d (got shape {act.shape})")


def obs_dim(space: gym.Space) -> int:
    return int(math.prod(space.shape))


def space_shapes(observation_space: gym.Space, action_space: gym.Space) -> dict:
    """:class:`RunContext`'s ``obs_dim``, ``action_shape`` and ``discrete`` for the run's env."""
    return {"obs_dim": obs_dim(observation_space), "action_shape": tuple(action_space.shape),
            "discrete": isinstance(action_space, gym.spaces.Discrete)}


def default_source_names(config: Config) -> list[str]:
    domain = domain_of(config)
    return list(SOURCE_TASKS.get(domain, []))


class SharedCounters:
    """Global counters in shared memory, each increment under one lock (once per rollout)."""

    NAMES = COUNTER_NAMES

    def __init__(self, ctx):
        self._array = ctx.Array("q", len(self.NAMES))  # int64, with its own lock
        self._index = {n: i for i, n in enumerate(self.NAMES)}
        self.set(Counter.LEARNING_START_EPISODE, -1)

    def add(self, **amounts: int) -> tuple[int, ...]:
        """Add to several counters atomically; returns the new values in NAMES order."""
        with self._array.get_lock():
            # The raw ctypes array under the one lock: the synchronized wrapper would take the
            # (reentrant) lock again for every read and write.
            raw = self._array.get_obj()
            for name, amount in amounts.items():
                raw[self._index[name]] += amount
            return tuple(raw)

    def get(self, name: str) -> int:
        """One counter, read without the lock (an aligned int64 read is whole); hot-path safe."""
        return self._array.get_obj()[self._index[name]]

    def set(self, name: str, value: int) -> None:
        with self._array.get_lock():
            self._array[self._index[name]] = value

    def snapshot(self) -> dict[str, int]:
        with self._array.get_lock():
            return dict(zip(self.NAMES, self._array[:]))

    def load(self, values: dict[str, int]) -> None:
        with self._array.get_lock():
            for name, v in values.items():
                if name in self._index:
                    self._array[self._index[name]] = int(v)


@dataclass
class RunContext:
    """Everything shared between the supervisor and its children."""

    config: Config
    actor: Actor
    critic: Critic
    optimizer: torch.optim.Optimizer
    counters: SharedCounters
    metrics: Any  # mp.Queue of small dicts, children → supervisor
    stop: Any  # mp.Event: set by the supervisor (or a fatal child) to end the run
    source_paths: list[str] = field(default_factory=list)
    # The env's shapes (space_shapes), so that no child has to build an env to learn them.
    obs_dim: int = 0
    action_shape: tuple = ()  # () for Discrete actions
    discrete: bool = True
    n_options: int = 0  # PTF: one per source; Deep-CAPS: the sources plus the primitives
    option_store: Any = None  # a3c_ptf.shared.ParameterStore of the option network
    transitions: Any = None  # mp.Queue of rollout batches, workers → option learner
    #: The supervisor's pid (0: the child's parent). A child forked by the forkserver has the
    #: server as its parent, which outlives a killed supervisor (its children keep it alive).
    supervisor_pid: int = 0


def supervisor_of(ctx) -> int:
    """The pid whose end ends a child (:func:`process_alive`): the supervisor's, else (a
    context without one, e.g. Ray's learner actor) the parent's."""
    return getattr(ctx, "supervisor_pid", 0) or os.getppid()


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (a child's check, each rollout, that its supervisor is
    still there: killed with SIGKILL it tells nobody)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's: it exists
        return True
    return True


def worker_seed(config: Config, rank: int, restart: int = 0) -> int:
    """Distinct seeds per worker and per restart of that worker."""
    return config.seed + 1000 * rank + 1_000_003 * restart


def np_float(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)
