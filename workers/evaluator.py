"""Greedy (or sampled) evaluation episodes of a checkpoint or a source policy.

``launch.py --evaluate PATH|default --task TASK --episodes N`` ends with the line
``success=<fraction> discounted_return=<mean>``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from a3c_ptf.checkpoint import LoadError, check_checkpoint, check_fits, load_safe
from a3c_ptf.config import Config
from a3c_ptf.sb3 import is_sb3_zip
from a3c_ptf.sources import SOURCES_DIR, load_source
from workers.common import build_models, make_env, resolve_task
from workers.recording import GifRecorder, check_record_path


def evaluate(policy, env, episodes: int, gamma: float = 0.99, greedy: bool = True,
             seed: int = 0, starts=None, on_step=None) -> dict:
    """Run episodes; ``policy`` has ``greedy(obs)`` and ``act(obs, generator)``.

    ``starts`` (optional): a list of reset options per episode, e.g. every free grid cell.
    ``on_step`` (optional): called after every reset and step, e.g. to record a frame.
    """
    generator = torch.Generator().manual_seed(seed)
    discrete = hasattr(env.action_space, "n")
    successes, returns, lengths = [], [], []
    runs = starts if starts is not None else [None] * episodes
    for i, start in enumerate(runs):
        obs, _ = env.reset(seed=seed + i, options=start)
        if on_step is not None:
            on_step()
        disc, discount, length = 0.0, 1.0, 0
        while True:
            with torch.no_grad():
                a = policy.greedy(obs) if greedy else policy.act(obs, generator)
            if not discrete:
                a = np.clip(a, -1.0, 1.0)
            obs, r, terminated, truncated, info = env.step(a)
            if on_step is not None:
                on_step()
            disc += discount * float(r)
            discount *= gamma
            length += 1
            if terminated or truncated:
                break
        # Envs that do not report success (plain Gymnasium ids) count a termination as one.
        successes.append(float(info.get("is_success", terminated)))
        returns.append(disc)
        lengths.append(length)
    return {"success": float(np.mean(successes)), "discounted_return": float(np.mean(returns)),
            "length": float(np.mean(lengths)), "episodes": len(runs)}


def load_policy(path: str, config: Config, env):
    """A policy object from a source-policy file or a run checkpoint (never running its code).

    A damaged file is one LoadError line: the checkpoint's parts are checked
    (``check_checkpoint``), and its actor against a network built on the meta device, before
    anything is allocated from what the file declares.
    """
    if is_sb3_zip(path):
        return load_source(path, env)
    obj = load_safe(path)
    fmt = obj.get("format")
    if isinstance(fmt, str) and fmt.startswith("a3c_ptf.source"):
        return load_source(path, env)
    if "actor" not in obj or "config" not in obj:
        raise LoadError(f"{path}: neither a source-policy file nor a checkpoint of this project")
    check_checkpoint(obj, Path(path))
    saved = Config.from_dict(obj["config"])
    check_fits(lambda: build_models(saved, env.observation_space, env.action_space)[0],
               obj["actor"], path, "actor")
    actor, _ = build_models(saved, env.observation_space, env.action_space)
    actor.load_state_dict(obj["actor"])
    actor.eval()
    return actor


def evaluate_command(path: str, config: Config, episodes: int, sample: bool = False,
                     record: str | None = None) -> int:
    torch.set_num_threads(1)
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1 (got {episodes})")
    label, task = resolve_task(config)
    gif = check_record_path(record) if record is not None else None
    env = make_env(config, render_mode="rgb_array" if gif else None)
    if path == "default":
        if task is None:
            raise ValueError("--evaluate default needs a named --task (its shipped source)")
        path = str(SOURCES_DIR / f"{task}.pt")
        if not Path(path).exists():
            raise ValueError(f"no shipped source policy for {task} (looked for {path})")
    policy = load_policy(path, config, env)
    recorder = GifRecorder(env, gif) if gif else None
    result = evaluate(policy, env, episodes, gamma=config.gamma, greedy=not sample,
                      seed=config.seed, on_step=recorder)
    print(f"evaluated {path} on {label}: {result['episodes']} "
          f"{'sampled' if sample else 'greedy'} episodes, mean length {result['length']:.1f}")
    if recorder is not None:
        print(f"recorded {recorder.save()} ({len(recorder.frames)} frames kept of "
              f"{recorder.calls})")
    print(f"success={result['success']:.3f} discounted_return={result['discounted_return']:.4f}")
    return 0
