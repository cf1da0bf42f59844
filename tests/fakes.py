"""Fake source policies for tests: fresh, untrained actors in the source-policy format."""
from pathlib import Path

import torch

from a3c_ptf.networks import Actor
from a3c_ptf.sources import save_source
from envs.tasks import get_task


def fake_sources(folder: Path, task: str = "grid-G1", n: int = 2, names=None) -> list[str]:
    """``n`` source files for ``task``'s spaces (named ``names``), independent of sources/*.pt."""
    env = get_task(task).make()
    names = list(names) if names is not None else [f"fake{i}" for i in range(n)]
    paths = []
    for i, name in enumerate(names):
        torch.manual_seed(100 + i)
        actor = Actor(env.observation_space.shape[0], env.action_space)
        paths.append(str(save_source(Path(folder) / f"{name}.pt", actor, env.observation_space,
                                     env.action_space, task=name, hidden=64,
                                     activation="relu")))
    return paths
