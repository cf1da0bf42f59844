"""Figures for docs/RAY.md: what one rollout sends over Ray, and how fast the server applies pushes.

    python benchmarks/ray_bench.py [--task grid-gprime] [--clients 1 2 4] [--seconds 5]

1. Bytes per rollout, from the tensor sizes (and as Ray's pickle frames them): the gradient up,
   the fresh weights down, the transitions batch (PTF), the option network (PTF, when its
   version moved).
2. The server's apply cost in one process (``ParameterServer.push``: copy in, Adam step, weights
   out), and the same push against the local backend's hand-over + shared Adam step.
3. Pushes per second a Ray parameter server applies for 1..k clients that do nothing but push
   (grid-sized gradients), with the fraction of its time spent applying them.
"""
from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.networks import build_option_network  # noqa: E402
from a3c_ptf.shared import SharedAdam, hand_over_gradients  # noqa: E402
from workers.common import build_models, make_env, obs_dim  # noqa: E402


def rollout_bytes(config: Config, n_sources: int = 4) -> dict[str, int]:
    """Bytes of each message of one ``t_max``-step rollout (raw float32/int64 payloads)."""
    env = make_env(config)
    actor, critic = build_models(config, env.observation_space, env.action_space)
    n_params = sum(p.numel() for p in list(actor.parameters()) + list(critic.parameters()))
    d = obs_dim(env.observation_space)
    action = 8 if not env.action_space.shape else 4 * int(np.prod(env.action_space.shape))
    row = 2 * 4 * d + action + 4 + 4 + 8 + 4 * n_sources  # s, s', a, r, terminated, o, m
    net = build_option_network(config, d, n_sources)
    return {"parameters": n_params, "gradient": 4 * n_params, "weights": 4 * n_params,
            "transitions": config.t_max * row,
            "option_network": 4 * sum(p.numel() for p in net.parameters())}


def pickled_bytes(config: Config) -> dict[str, int]:
    """The same messages as Ray's serializer frames them (pickle protocol 5, in-band)."""
    sizes = rollout_bytes(config)
    grads = np.zeros(sizes["parameters"], np.float32)
    counts = {"env_steps": 32, "episodes": 0, "updates": 1, "batches_pushed": 1}
    reply = (grads, {k: 0 for k in ("env_steps", "episodes", "updates", "batches_pushed",
                                    "batches_dropped", "learning_start_episode",
                                    "option_updates", "transitions_received")}, False)
    return {"push": len(pickle.dumps((grads, [], counts), protocol=5)),
            "reply": len(pickle.dumps(reply, protocol=5))}


def _grid_models(config: Config):
    env = make_env(config)
    return env, build_models(config, env.observation_space, env.action_space)


def local_push_cost(config: Config, n: int = 2000) -> float:
    """Seconds per local-backend push: hand the gradients over and step the shared Adam."""
    _, (actor, critic) = _grid_models(config)
    _, (g_actor, g_critic) = _grid_models(config)
    for m in (g_actor, g_critic):
        m.share_memory()
    opt = SharedAdam(list(g_actor.parameters()) + list(g_critic.parameters()), lr=config.lr)
    for p in list(actor.parameters()) + list(critic.parameters()):
        p.grad = torch.randn_like(p) * 1e-3
    t0 = time.perf_counter()
    for _ in range(n):
        hand_over_gradients(actor, g_actor)
        hand_over_gradients(critic, g_critic)
        opt.step()
    return (time.perf_counter() - t0) / n


def ps_apply_cost(config: Config, n: int = 2000) -> float:
    """Seconds per ``ParameterServer.push`` in one process (no Ray): the server's own limit."""
    from cluster.actors import ParameterServer

    env, _ = _grid_models(config)
    ps = ParameterServer(config.to_dict(), env.observation_space, env.action_space)
    grads = np.random.default_rng(0).normal(0, 1e-3, rollout_bytes(config)["parameters"]) \
        .astype(np.float32)
    t0 = time.perf_counter()
    for _ in range(n):
        ps.push(grads, [], {"env_steps": 32, "updates": 1})
    return (time.perf_counter() - t0) / n


class Pusher:
    """A client that only pushes grid-sized gradients (a worker with an infinitely fast env)."""

    def __init__(self, n_params: int):
        torch.set_num_threads(1)
        self.grads = np.random.default_rng(1).normal(0, 1e-3, n_params).astype(np.float32)

    def run(self, ps, seconds: float) -> int:
        import ray

        done, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            ray.get(ps.push.remote(self.grads, [], {"env_steps": 32, "updates": 1}))
            done += 1
        return done


def ray_push_rate(config: Config, clients: int, seconds: float) -> dict[str, float]:
    """Pushes/s the server applies with ``clients`` pushing flat out, and its busy fraction."""
    import ray

    from cluster.actors import ParameterServer

    env, _ = _grid_models(config)
    ps = ray.remote(num_cpus=0)(ParameterServer).remote(config.to_dict(), env.observation_space,
                                                        env.action_space)
    pushers = [ray.remote(num_cpus=0)(Pusher).remote(rollout_bytes(config)["parameters"])
               for _ in range(clients)]
    ray.get([ps.pull.remote()] + [p.run.remote(ps, 0.5) for p in pushers])  # warm up
    before = ray.get(ps.stats.remote())
    t0 = time.monotonic()
    total = sum(ray.get([p.run.remote(ps, seconds) for p in pushers]))
    wall = time.monotonic() - t0
    after = ray.get(ps.stats.remote())
    for a in pushers + [ps]:
        ray.kill(a)
    return {"clients": clients, "pushes_per_s": total / wall,
            "busy": (after["busy_s"] - before["busy_s"]) / wall,
            "cpu": (after["cpu_s"] - before["cpu_s"]) / wall,
            "round_trip_ms": 1e3 * wall * clients / max(total, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="grid-gprime")
    p.add_argument("--clients", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--seconds", type=float, default=5.0)
    args = p.parse_args()
    torch.set_num_threads(1)
    config = Config(algo="ptf-a3c", task=args.task)
    sizes, framed = rollout_bytes(config), pickled_bytes(config)
    total = sizes["gradient"] + sizes["weights"] + sizes["transitions"] + sizes["option_network"]
    print(f"{args.task}: {sizes['parameters']:,} actor+critic parameters; per {config.t_max}-step "
          f"rollout: gradient {sizes['gradient']:,} B up (pickled {framed['push']:,}), weights "
          f"{sizes['weights']:,} B down (pickled {framed['reply']:,}), transitions "
          f"{sizes['transitions']:,} B, option network {sizes['option_network']:,} B; "
          f"PTF total {total:,} B, A3C {sizes['gradient'] + sizes['weights']:,} B")
    local, ps = local_push_cost(config), ps_apply_cost(config)
    print(f"apply cost per push: local hand-over + shared Adam {1e6 * local:.0f} us; "
          f"ParameterServer.push in one process {1e6 * ps:.0f} us (≤ {1 / ps:,.0f} pushes/s)")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import ray

    ray.init(num_cpus=max(args.clients) + 1, include_dashboard=False, log_to_driver=False,
             object_store_memory=128 << 20, logging_level="WARNING")
    try:
        for k in args.clients:
            r = ray_push_rate(config, k, args.seconds)
            print(f"Ray: {k} client(s): {r['pushes_per_s']:,.0f} pushes/s applied "
                  f"({r['pushes_per_s'] * config.t_max:,.0f} env steps/s of 32-step rollouts), "
                  f"server applying {100 * r['busy']:.0f} % of the time, its process on a CPU "
                  f"{100 * r['cpu']:.0f} %, round trip {r['round_trip_ms']:.2f} ms")
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
