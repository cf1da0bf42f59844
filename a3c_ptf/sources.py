"""Source policies (SPEC §7): save, load without running code, and check against an env.

A source file is a plain ``torch.save`` dict — the actor's weights and the metadata needed to
rebuild and validate it (spaces, architecture, task) — loaded with ``weights_only=True``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from a3c_ptf.checkpoint import LoadError, load_safe, save_atomic
from a3c_ptf.networks import Actor
from a3c_ptf.sb3 import is_sb3_zip, load_sb3

FORMAT = "a3c_ptf.source/1"

#: Where the project's own trained source policies live, one file per source task.
SOURCES_DIR = Path(__file__).resolve().parent.parent / "sources"


def describe_space(space: gym.Space) -> dict:
    """A plain-data description of a Discrete or Box space."""
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "shape": list(space.shape),
                "low": [float(x) for x in np.ravel(space.low)],
                "high": [float(x) for x in np.ravel(space.high)]}
    raise ValueError(f"only Box and Discrete spaces are supported, got {type(space).__name__}")


def build_space(desc: dict) -> gym.Space:
    """The inverse of :func:`describe_space`."""
    if desc["type"] == "Discrete":
        return gym.spaces.Discrete(desc["n"])
    shape = tuple(desc["shape"])
    return gym.spaces.Box(np.array(desc["low"], np.float32).reshape(shape),
                          np.array(desc["high"], np.float32).reshape(shape), dtype=np.float32)


def space_mismatch(desc: dict, space: gym.Space) -> str | None:
    """Why a saved space description does not fit ``space``, or None if it does."""
    have = describe_space(space)
    if desc["type"] != have["type"]:
        return f"{desc['type']} vs the env's {have['type']}"
    if desc["type"] == "Discrete":
        return None if desc["n"] == have["n"] else f"{desc['n']} actions vs the env's {have['n']}"
    if desc["shape"] != have["shape"]:
        return f"shape {tuple(desc['shape'])} vs the env's {tuple(have['shape'])}"
    return None


@dataclass
class SourcePolicy:
    """A fixed, trained actor from a source task, used as an option's intra-option policy."""

    actor: Actor
    meta: dict
    path: Path | None = None

    @property
    def name(self) -> str:
        return self.meta.get("task") or (self.path.stem if self.path else "source")

    @property
    def discrete(self) -> bool:
        return self.actor.discrete

    @torch.no_grad()
    def dist_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(probs,)`` or ``(mean, std)`` on a batch of observations (no gradient)."""
        return self.actor.dist_params(obs)

    def greedy(self, obs: np.ndarray):
        return self.actor.greedy(obs)

    def act(self, obs: np.ndarray, generator: torch.Generator | None = None):
        return self.actor.act(obs, generator)

    def check_env(self, env: gym.Env) -> None:
        """Raise ValueError (one line) if this source cannot act in ``env``."""
        for what, space in (("observation", env.observation_space), ("action", env.action_space)):
            why = space_mismatch(self.meta[f"{what}_space"], space)
            if why:
                raise ValueError(f"source {self.path or self.name}: {what} space does not match "
                                 f"the target env ({why})")


def save_source(path, actor: Actor, observation_space, action_space, *, task: str,
                hidden: int, activation: str, **extra) -> Path:
    """Write ``actor`` as a source-policy file (atomically)."""
    obj = {
        "format": FORMAT,
        "task": task,
        "observation_space": describe_space(observation_space),
        "action_space": describe_space(action_space),
        "architecture": {"hidden": [hidden, hidden], "activation": activation},
        "actor": {k: v.detach().clone() for k, v in actor.state_dict().items()},
        **extra,
    }
    return save_atomic(obj, path)


def load_source(path, env: gym.Env | None = None) -> SourcePolicy:
    """Load a source-policy file (or a Stable-Baselines3 zip) safely; with ``env``, check it fits."""
    path = Path(path)
    if is_sb3_zip(path):
        return load_sb3(path, env)
    obj = load_safe(path)
    if obj.get("format") != FORMAT:
        raise LoadError(f"{path}: not a source-policy file (format {obj.get('format')!r}, "
                        f"expected {FORMAT!r})")
    try:
        obs_space = build_space(obj["observation_space"])
        act_space = build_space(obj["action_space"])
        arch = obj["architecture"]
        actor = Actor(int(math.prod(obs_space.shape)), act_space, hidden=tuple(arch["hidden"]),
                      activation=arch["activation"])
        actor.load_state_dict(obj["actor"])
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise LoadError(f"{path}: malformed source-policy file ({type(e).__name__}: {e})") from None
    actor.eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    src = SourcePolicy(actor, {k: v for k, v in obj.items() if k != "actor"}, path)
    if env is not None:
        src.check_env(env)
    return src


def default_source_paths(domain: str) -> list[Path]:
    """The shipped sources of a domain (grid G1–G4, pinball G1–G3, reacher R1–R4)."""
    from envs.tasks import SOURCE_TASKS

    if domain not in SOURCE_TASKS:
        raise ValueError(f"no shipped sources for {domain!r}; pass --sources FILE [FILE ...]")
    return [SOURCES_DIR / f"{name}.pt" for name in SOURCE_TASKS[domain]]
