"""Stable-Baselines3 PPO / A2C zips as source policies: the same distributions as SB3's own
policy, read without unpickling anything, refused in one line when they cannot be read safely."""
from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

from a3c_ptf.checkpoint import LoadError
from a3c_ptf.config import Config
from a3c_ptf.sources import load_source
from tests.tb import scalars
from workers.supervisor import train

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in requirements-bench.txt")


@pytest.fixture(scope="module")
def grid_zip(tmp_path_factory):
    """A PPO MlpPolicy trained briefly on grid-G1 (the default Tanh 64×64 net)."""
    env = gym.make("ptf/GridWorld-v0", goal=(3, 18))
    model = sb3.PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=2, seed=0,
                    device="cpu")
    model.learn(1024)
    path = tmp_path_factory.mktemp("sb3") / "grid_ppo.zip"
    model.save(path)
    return path, model


def _states(env_id, n=100, **kwargs):
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    out = []
    while len(out) < n:
        out.append(obs)
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    return torch.as_tensor(np.array(out), dtype=torch.float32)


def test_a_discrete_ppo_source_gives_sb3s_own_action_probabilities(grid_zip):
    path, model = grid_zip
    env = gym.make("ptf/GridWorld-v0", goal=(3, 18))
    source = load_source(path, env)
    obs = _states("ptf/GridWorld-v0", goal=(3, 18))
    with torch.no_grad():
        theirs = model.policy.get_distribution(obs).distribution.probs
    (ours,) = source.dist_params(obs)
    assert ours.shape == (100, 4)
    assert torch.allclose(ours, theirs, atol=1e-5)
    assert source.name == "grid_ppo" and source.discrete


def test_a_box_a2c_source_gives_sb3s_own_mean_and_state_independent_std(tmp_path):
    model = sb3.A2C("MlpPolicy", "Pendulum-v1", seed=0, device="cpu",
                    policy_kwargs={"net_arch": [32, 16], "activation_fn": torch.nn.ReLU,
                                   "log_std_init": -0.5})
    model.learn(200)
    model.save(tmp_path / "pendulum_a2c.zip")
    source = load_source(tmp_path / "pendulum_a2c.zip", gym.make("Pendulum-v1"))
    obs = _states("Pendulum-v1")
    with torch.no_grad():
        d = model.policy.get_distribution(obs).distribution
    mean, std = source.dist_params(obs)
    assert torch.allclose(mean, d.mean, atol=1e-5) and torch.allclose(std, d.stddev, atol=1e-5)
    assert (std == std[0]).all() and not source.actor.stackable
    assert source.meta["architecture"] == {"hidden": [32, 16], "activation": "relu"}
    assert source.meta["observation_space"]["high"] == [1.0, 1.0, 8.0]
    with pytest.raises(ValueError, match="observation space does not match"):
        source.check_env(gym.make("ptf/Pinball-v0"))


def test_a_short_ptf_a3c_run_draws_on_an_sb3_source(grid_zip, tmp_path):
    path, _ = grid_zip
    config = Config(algo="ptf-a3c", task="grid-g", workers=1, total_steps=1200,
                    sources=[str(path), "sources/grid-G3.pt"], learning_starts=200,
                    logdir=str(tmp_path), run_name="run", log_every=0.3, seed=1)
    assert train(config, quiet=True) == 0
    tags = set(scalars(tmp_path / "run"))
    assert {"ptf/f", "ptf/beta", "ptf/option_share/grid_ppo",
            "ptf/option_share/grid-G3"} <= tags, sorted(tags)


def _rewrite(src, dst, edit):
    """A copy of an SB3 zip with its data JSON changed by ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.namelist():
            blob = zin.read(item)
            if item == "data":
                data = json.loads(blob)
                edit(data)
                blob = json.dumps(data).encode()
            zout.writestr(item, blob)
    return dst


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(use_sde=True), "uses gSDE"),
    (lambda d: d["policy_class"].update(__init__="<function SACPolicy.__init__ at 0x0>"),
     "its policy is SACPolicy"),
    (lambda d: d.update(policy_kwargs={"activation_fn": "<class 'torch.nn.modules.activation"
                                                        ".ELU'>"}), "its activation_fn is"),
    (lambda d: d.update(policy_kwargs={"net_arch": [32]}), "does not match its weights"),
    (lambda d: d["observation_space"].update({":type:": "<class 'gymnasium.spaces.dict.Dict'>"}),
     "its observation space is <class 'gymnasium.spaces.dict.Dict'>"),
])
def test_what_cannot_be_read_safely_is_refused_in_one_line(grid_zip, tmp_path, edit, message):
    bad = _rewrite(grid_zip[0], tmp_path / "bad.zip", edit)
    with pytest.raises(LoadError, match="not a usable Stable-Baselines3 source") as e:
        load_source(bad)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_the_command_line_takes_an_sb3_zip(grid_zip, capsys):
    import launch

    assert launch.main(["--evaluate", str(grid_zip[0]), "--task", "grid-G1",
                        "--episodes", "2"]) == 0
    assert "discounted_return=" in capsys.readouterr().out
    assert launch.main(["--evaluate", str(grid_zip[0]), "--task", "pinball-G1",
                        "--episodes", "1"]) == 2
    assert "observation space does not match" in capsys.readouterr().err
