"""Source policies (docs/SOURCES.md): save, load without running code, and check against an env.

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

from a3c_ptf.checkpoint import (LoadError, check_fits, load_safe, save_atomic,
                                tensor_dict_problem)
from a3c_ptf.networks import ACTIVATIONS, Actor
from a3c_ptf.sb3 import is_sb3_zip, load_sb3
from a3c_ptf.source_files import (PRIMITIVE_NAMES, SOURCES_DIR, default_source_paths,  # noqa: F401
                                  primitive_source_paths)

FORMAT = "a3c_ptf.source/1"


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


def space_problem(desc) -> str | None:
    """Why ``desc`` is not a description :func:`build_space` can rebuild, or None."""
    def whole(x, least=1):
        return isinstance(x, int) and not isinstance(x, bool) and x >= least

    if not isinstance(desc, dict) or desc.get("type") not in ("Discrete", "Box"):
        return "not a Discrete or Box space description"
    if desc["type"] == "Discrete":
        return None if whole(desc.get("n")) else f"Discrete n is {desc.get('n')!r:.40}"
    shape = desc.get("shape")
    if not isinstance(shape, list) or not all(whole(d) for d in shape):
        return f"Box shape is {shape!r:.40}, not a list of sizes"
    for bound in ("low", "high"):
        values = desc.get(bound)
        # The bounds must be spelled out, one per element: a file cannot declare a Box larger
        # than itself.
        if not isinstance(values, list) or len(values) != math.prod(shape) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            return f"Box {bound} is not {math.prod(shape)} numbers"
    return None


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
                hidden: int | tuple[int, ...], activation: str, **extra) -> Path:
    """Write ``actor`` as a source-policy file (atomically); ``hidden``: the layers' widths
    (an int: two layers of it). An actor with a σ bound or floor (``--std-max``,
    ``--std-min``) records it."""
    hidden = [hidden, hidden] if isinstance(hidden, int) else [int(h) for h in hidden]
    architecture = {"hidden": hidden, "activation": activation}
    for bound in ("std_max", "std_min"):
        if getattr(actor, bound, 0.0):
            architecture[bound] = float(getattr(actor, bound))
    obj = {
        "format": FORMAT,
        "task": task,
        "observation_space": describe_space(observation_space),
        "action_space": describe_space(action_space),
        "architecture": architecture,
        "actor": {k: v.detach().clone() for k, v in actor.state_dict().items()},
        **extra,
    }
    return save_atomic(obj, path)


def load_source(path, env: gym.Env | None = None) -> SourcePolicy:
    """Load a source-policy file (or a Stable-Baselines3 zip) safely; with ``env``, check it fits.

    Every part is checked before it is used (docs/RELIABILITY.md): a damaged or foreign file is
    one LoadError line, never an error from deep inside torch or gymnasium.
    """
    path = Path(path)
    if is_sb3_zip(path):
        return load_sb3(path, env)
    obj = load_safe(path)
    if obj.get("format") != FORMAT:
        raise LoadError(f"{path}: not a source-policy file (format {obj.get('format')!r:.80}, "
                        f"expected {FORMAT!r})")
    arch = obj.get("architecture")
    problems = [*(why and f"{what}: {why}" for what in ("observation_space", "action_space")
                  if (why := space_problem(obj.get(what)))),
                tensor_dict_problem(obj.get("actor"))]
    if not isinstance(arch, dict) or not isinstance(arch.get("hidden"), list) or not all(
            isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in arch["hidden"]):
        problems.append("architecture hidden is not a list of layer sizes")
    # The names as a tuple: a dict lookup of an unhashable value (a list) would raise.
    elif arch.get("activation") not in tuple(ACTIVATIONS):
        problems.append(f"architecture activation {arch.get('activation')!r:.40} is not one of "
                        f"{', '.join(ACTIVATIONS)}")
    else:
        problems += [f"architecture {bound} {arch.get(bound)!r:.40} is not a number ≥ 0"
                     for bound in ("std_max", "std_min")
                     if not _valid_std_bound(arch.get(bound, 0.0))]
    if not isinstance(obj.get("task", ""), str):
        problems.append("task is not a name")
    why = next((p for p in problems if p), None)
    if why:
        raise LoadError(f"{path}: malformed source-policy file ({why})")
    try:
        obs_space = build_space(obj["observation_space"])
        act_space = build_space(obj["action_space"])
    except (ValueError, TypeError, OverflowError) as e:  # e.g. a NaN bound: gymnasium says no
        raise LoadError(f"{path}: malformed source-policy file (a space gymnasium refuses: "
                        f"{str(e).strip()[:120]})") from None
    if env is not None:  # before building anything: the clearest message for the commonest misfit
        SourcePolicy(None, obj, path).check_env(env)

    def make():
        return Actor(int(math.prod(obs_space.shape)), act_space, hidden=tuple(arch["hidden"]),
                     activation=arch["activation"], std_max=float(arch.get("std_max", 0.0)),
                     std_min=float(arch.get("std_min", 0.0)))

    check_fits(make, obj["actor"], path, "actor")
    actor = make()
    actor.load_state_dict(obj["actor"])
    actor.eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    return SourcePolicy(actor, {k: v for k, v in obj.items() if k != "actor"}, path)


def _valid_std_bound(value) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value >= 0)
