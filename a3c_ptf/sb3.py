"""Stable-Baselines3 PPO / A2C ``MlpPolicy`` zips as source policies, read without unpickling.

An SB3 zip holds ``policy.pth`` (a plain state dict: read with ``weights_only=True``) and
``data``, a JSON file in which every non-JSON object is a cloudpickle blob under
``:serialized:`` next to readable copies of its attributes. Only the readable copies are used:
the policy class's name, ``use_sde``, ``policy_kwargs`` (net_arch, activation_fn) and the spaces'
shapes and bounds. Anything the zip needs that cannot be read that way is refused. Stable-Baselines3
itself is not imported.

What a source is here: the actor of SB3's ``ActorCriticPolicy`` — the ``mlp_extractor.policy_net``
layers, then ``action_net``; logits for Discrete, for Box the Gaussian mean (no squashing) with
SB3's state-independent ``std = exp(log_std)``.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
import stat
import warnings
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from a3c_ptf.checkpoint import LoadError
from a3c_ptf.networks import ACTIVATIONS as NETWORK_ACTIVATIONS
from a3c_ptf.networks import Actor

FORMAT = "sb3.zip"
#: SB3's activation classes (their names in ``policy_kwargs``) that this project's Actor has.
ACTIVATIONS = {a.module.__name__: name for name, a in NETWORK_ACTIVATIONS.items()}
#: A zip entry larger than this is not an MlpPolicy; reading it whole would only risk memory.
MAX_ENTRY_BYTES = 256 * 2**20
_POLICY_CLASSES = ("ActorCriticPolicy",)  # what "MlpPolicy" is for PPO and A2C


def is_sb3_zip(path) -> bool:
    """An SB3 save (a zip with ``data`` and ``policy.pth``); torch.save files are zips too.

    Only a regular file is opened: a FIFO would block the open, a folder is not a zip."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return False
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False
    return {"data", "policy.pth"} <= names


class SB3Actor(Actor):
    """SB3's actor in this project's Actor interface (``dist_params``, ``act``, ``greedy``)."""

    def __init__(self, obs_dim: int, action_space, hidden: tuple[int, ...], activation: str):
        super().__init__(obs_dim, action_space, hidden=hidden, activation=activation)
        if not self.discrete:
            del self.std_head  # SB3's std does not depend on the state
            self.log_std = nn.Parameter(torch.zeros(self.action_dim))

    @property
    def stackable(self) -> bool:
        """Whether SourceStack's batched heads (tanh mean, softplus std) compute this actor."""
        return self.discrete

    def _heads(self, obs: Tensor) -> tuple[Tensor, ...]:
        h = self.trunk(obs)
        if self.discrete:
            return (self.logits_head(h),)
        mean = self.mean_head(h)
        return mean, torch.exp(self.log_std).expand_as(mean)

    @torch.no_grad()
    def act(self, obs: np.ndarray, generator: torch.Generator | None = None):
        if self.discrete:
            return super().act(obs, generator)
        mean, std = self._heads(torch.as_tensor(obs, dtype=torch.float32))
        return (mean + std * torch.randn(mean.shape, generator=generator)).numpy()

    def numpy_sampler(self):
        if self.discrete:
            return super().numpy_sampler()

        def sample(obs, rng):
            mean, std = self.act_params(obs)
            return (mean + std * rng.standard_normal(mean.shape)).astype(np.float32)
        return sample

    @torch.no_grad()
    def act_params(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, std = self._heads(torch.as_tensor(obs, dtype=torch.float32))
        return mean.numpy(), std.numpy()


def _refuse(path, why: str):
    raise LoadError(f"{path}: not a usable Stable-Baselines3 source: {why}")


def _read(z: zipfile.ZipFile, name: str, path) -> bytes:
    info = z.getinfo(name)
    if info.file_size > MAX_ENTRY_BYTES:
        _refuse(path, f"its {name} is {info.file_size} bytes (more than an MlpPolicy's)")
    return z.read(name)


_NUMBER = re.compile(r"^[-+]?(?:inf|nan|\d+\.?\d*(?:e[-+]?\d+)?|\.\d+(?:e[-+]?\d+)?)$", re.I)


def _bounds(text, size: int) -> list[float] | None:
    """A numpy array's printed form, e.g. ``'[-1. -1. -8.]'``, as floats; None if abridged."""
    if not isinstance(text, str):
        return None
    tokens = text.replace("[", " ").replace("]", " ").split()
    if len(tokens) != size or not all(_NUMBER.match(t) for t in tokens):
        return None  # numpy abridges long arrays with '...'
    return [float(t) for t in tokens]


def _space(desc, what: str, path) -> dict:
    """This project's description of a space (see a3c_ptf.sources.describe_space)."""
    kind = desc.get(":type:", "") if isinstance(desc, dict) else ""
    if kind == "<class 'gymnasium.spaces.box.Box'>":
        shape = desc.get("_shape")
        if not isinstance(shape, list) or not all(isinstance(d, int) and d > 0 for d in shape):
            _refuse(path, f"its {what} space has no readable shape")
        out = {"type": "Box", "shape": shape}
        size = math.prod(shape)
        low, high = _bounds(desc.get("low"), size), _bounds(desc.get("high"), size)
        if low is not None and high is not None:
            out.update(low=low, high=high)
        return out
    if kind == "<class 'gymnasium.spaces.discrete.Discrete'>":
        n, start = str(desc.get("n", "")), str(desc.get("start", "0"))
        if not n.isdigit() or int(n) < 1:
            _refuse(path, f"its {what} space has no readable number of actions")
        if start != "0":
            _refuse(path, f"its Discrete {what} space starts at {start} (only 0 is supported)")
        return {"type": "Discrete", "n": int(n)}
    _refuse(path, f"its {what} space is {kind or 'unreadable'} (allowed: gymnasium Box or "
            f"Discrete)")


def _policy_arch(data: dict, path) -> tuple[str, list | None]:
    """(activation, the policy's net_arch if given) from the readable ``policy_kwargs``."""
    cls = data.get("policy_class")
    init = cls.get("__init__", "") if isinstance(cls, dict) else ""
    m = re.match(r"<function (\w+)\.__init__", init)
    name = m.group(1) if m else None
    if (not isinstance(cls, dict) or cls.get("__module__") != "stable_baselines3.common.policies"
            or name not in _POLICY_CLASSES):
        _refuse(path, f"its policy is {name or 'unreadable'} (allowed: the MlpPolicy of PPO or "
                f"A2C, i.e. ActorCriticPolicy)")
    if data.get("use_sde"):
        _refuse(path, "it uses gSDE (use_sde=True); only the plain Gaussian is supported")
    kwargs = data.get("policy_kwargs") or {}
    if not isinstance(kwargs, dict):
        _refuse(path, "its policy_kwargs are unreadable")
    if kwargs.get("squash_output"):
        _refuse(path, "it squashes its actions (squash_output=True)")
    extractor = kwargs.get("features_extractor_class")
    if extractor is not None and "FlattenExtractor" not in str(extractor):
        _refuse(path, f"its features extractor is {extractor} (allowed: FlattenExtractor)")
    act = kwargs.get("activation_fn", "<class 'torch.nn.modules.activation.Tanh'>")
    m = re.match(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>$", str(act))
    if not m or m.group(1) not in ACTIVATIONS:
        _refuse(path, f"its activation_fn is {act} (allowed: {', '.join(ACTIVATIONS)})")
    arch = kwargs.get("net_arch")
    if isinstance(arch, dict):
        arch = arch.get("pi")
    return ACTIVATIONS[m.group(1)], arch


def _layers(state: dict, path) -> list[tuple[Tensor, Tensor]]:
    """The policy MLP's (weight, bias) pairs in order, from ``mlp_extractor.policy_net.<i>``."""
    for key in state:
        if key.startswith(("mlp_extractor.shared_net", "features_extractor.",
                           "pi_features_extractor.")):
            _refuse(path, f"its network has {key} (shared layers or a features extractor with "
                    f"weights; only the plain MlpPolicy is supported)")
    index = sorted({int(m.group(1)) for k in state
                    if (m := re.match(r"mlp_extractor\.policy_net\.(\d+)\.weight$", k))})
    try:
        return [(state[f"mlp_extractor.policy_net.{i}.weight"],
                 state[f"mlp_extractor.policy_net.{i}.bias"]) for i in index]
    except KeyError as e:
        _refuse(path, f"its policy.pth lacks {e.args[0]}")


def load_sb3(path, env: gym.Env | None = None):
    """An SB3 PPO / A2C MlpPolicy zip as a :class:`a3c_ptf.sources.SourcePolicy`."""
    from a3c_ptf.sources import SourcePolicy, build_space

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            data_bytes, weights = _read(z, "data", path), _read(z, "policy.pth", path)
            version = (z.read("_stable_baselines3_version").decode(errors="replace").strip()
                       if "_stable_baselines3_version" in z.namelist() else "unknown")
    except (zipfile.BadZipFile, OSError, KeyError) as e:
        _refuse(path, f"unreadable zip ({type(e).__name__}: {e})")
    try:
        data = json.loads(data_bytes)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        _refuse(path, f"its data file is not JSON ({e})")
    if not isinstance(data, dict):
        _refuse(path, "its data file is not a JSON object")
    activation, arch = _policy_arch(data, path)
    obs_desc = _space(data.get("observation_space"), "observation", path)
    act_desc = _space(data.get("action_space"), "action", path)
    if obs_desc["type"] != "Box":
        _refuse(path, "its observation space is Discrete (only Box observations are supported)")
    if act_desc["type"] == "Box" and len(act_desc["shape"]) != 1:
        _refuse(path, f"its Box action space has shape {tuple(act_desc['shape'])} (must be 1-d)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            buffer = io.BytesIO(weights)
            state = torch.load(buffer, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (any failure of the safe unpickler is a refusal)
        _refuse(path, f"its policy.pth does not load safely ({type(e).__name__}: "
                f"{str(e).strip().splitlines()[0] if str(e).strip() else 'empty'})")
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        _refuse(path, "its policy.pth is not a dict of tensors")
    layers = _layers(state, path)
    hidden = [int(w.shape[0]) for w, _ in layers]
    if arch is not None and list(arch) != hidden:
        _refuse(path, f"its net_arch {arch} does not match its weights' layers {hidden}")
    obs_dim = math.prod(obs_desc["shape"])
    act_space = build_space(act_desc) if act_desc["type"] == "Discrete" else gym.spaces.Box(
        -np.inf, np.inf, shape=tuple(act_desc["shape"]), dtype=np.float32)
    actor = SB3Actor(obs_dim, act_space, tuple(hidden), activation)
    head = actor.logits_head if actor.discrete else actor.mean_head
    try:
        pairs = [*zip(actor._linears, layers),
                 (head, (state["action_net.weight"], state["action_net.bias"]))]
        with torch.no_grad():
            for layer, (w, b) in pairs:
                layer.weight.copy_(w)
                layer.bias.copy_(b)
            if not actor.discrete:
                actor.log_std.copy_(state["log_std"])
    except KeyError as e:
        _refuse(path, f"its policy.pth lacks {e.args[0]}")
    except RuntimeError as e:
        _refuse(path, f"its weights do not fit its own spaces ({str(e).splitlines()[0]})")
    actor.eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    meta = {"format": FORMAT, "task": None, "observation_space": obs_desc,
            "action_space": act_desc,
            "architecture": {"hidden": hidden, "activation": activation},
            "sb3_version": version}
    src = SourcePolicy(actor, meta, path)
    if env is not None:
        src.check_env(env)
    return src
