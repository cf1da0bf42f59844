"""sources/train.py's measurements of a source file (no training)."""
import math

import torch

from a3c_ptf.networks import Actor
from a3c_ptf.sources import save_source
from envs.tasks import get_task
from sources import train as source_training


def test_action_std_reads_a_known_sigma_over_the_sources_own_episodes(tmp_path, monkeypatch):
    monkeypatch.setitem(source_training.EPISODES, "pinball", 5)  # one episode measured
    env = get_task("pinball-G1").make()
    actor = Actor(env.observation_space.shape[0], env.action_space, hidden=(8, 8))
    with torch.no_grad():  # σ = softplus(b) + 1e-5 in every state: 0.3 on one dim, 0.05 on the other
        actor.std_head.weight.zero_()
        actor.std_head.bias.copy_(torch.log(torch.expm1(torch.tensor([0.3, 0.05]))))
    path = save_source(tmp_path / "s.pt", actor, env.observation_space, env.action_space,
                       task="pinball-G1", hidden=(8, 8), activation="relu")
    std = source_training.action_std(path, "pinball-G1")
    assert math.isclose(std["min"], 0.05 + 1e-5, rel_tol=1e-4)
    assert math.isclose(std["median"], 0.05 + 1e-5, rel_tol=1e-4)  # the lower of the middle two
    assert source_training.action_std(path, "grid-G1") is None  # discrete: no σ


def test_a_source_whose_sigma_collapsed_or_blew_up_is_degenerate():
    ok = {"min": 0.05, "median": 0.5}
    assert not source_training.degenerate(ok) and not source_training.degenerate(None)
    assert source_training.degenerate({**ok, "min": 1e-5})  # reacher-R3's
    assert source_training.degenerate({**ok, "median": 13.5})  # reacher-R2's
