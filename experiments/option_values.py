"""What a PTF run's option values say at its last checkpoint, beside π's own value.

  python -m experiments.option_values experiments/results/h-pinball-gprime/ptf-a3c/seed1

Plays π (sampled, as in training) for a few episodes of the run's task and prints, over the
states visited, the mean Q(s, o) of each option, how often it is the greedy one, and π's mean
V(s). Option values far above V(s) and within a few per cent of each other cannot tell the
options apart (docs/TRANSFER.md, finding 44). Runs from round 7 on also store the level and the
spread per log row (`option_value`, `option_value_spread`, `value` in progress.csv).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from a3c_ptf.checkpoint import load_checkpoint  # noqa: E402
from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.networks import build_option_network  # noqa: E402
from workers.common import build_models, make_env  # noqa: E402
from workers.driver import option_names  # noqa: E402


def option_values(run_dir: str | Path, episodes: int = 5, seed: int = 0) -> dict:
    """{"states": n, "value": mean V(s), "options": {name: (mean Q(s, o), greedy share)}}."""
    checkpoint, _ = load_checkpoint(Path(run_dir))
    if "option_network" not in checkpoint:
        raise ValueError(f"{run_dir}: the run has no option network (not PTF)")
    known = Config.__dataclass_fields__
    cfg = Config(**{k: v for k, v in checkpoint["config"].items() if k in known})
    env = make_env(cfg)
    actor, critic = build_models(cfg, env.observation_space, env.action_space)
    actor.load_state_dict(checkpoint["actor"])
    critic.load_state_dict(checkpoint["critic"])
    names = option_names(cfg, checkpoint["source_paths"])
    net = build_option_network(cfg, env.observation_space.shape[0], len(names))
    net.load_state_dict(checkpoint["option_network"])
    sample, rng, states = actor.numpy_sampler(), np.random.default_rng(seed), []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            states.append(obs)
            action = sample(obs, rng)
            obs, _, terminated, truncated, _ = env.step(
                action if actor.discrete else np.clip(action, -1.0, 1.0))
            done = terminated or truncated
    s = torch.as_tensor(np.asarray(states), dtype=torch.float32)
    with torch.no_grad():
        q, _ = net(s)
        v = critic(s).reshape(-1)
    greedy = q.argmax(1)
    return {"states": len(s), "value": float(v.mean()),
            "options": {n: (float(q[:, i].mean()), float((greedy == i).float().mean()))
                        for i, n in enumerate(names)}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="a PTF run's folder (its checkpoint.pt)")
    p.add_argument("--episodes", type=int, default=5, help="episodes of π to visit states with")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        out = option_values(args.run_dir, args.episodes, args.seed)
    except (ValueError, OSError) as e:  # LoadError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{out['states']} states, π's mean V(s) {out['value']:.4f}")
    for name, (q, share) in out["options"].items():
        print(f"  {name:<16} mean Q(s, o) {q:10.4f}   greedy on {share:6.1%} of the states")
    return 0


if __name__ == "__main__":
    sys.exit(main())
