"""sources/primitives.py: primitive policies as source-policy files (PTF's option set, round 5)."""
import numpy as np
import pytest
import torch

from a3c_ptf.call_and_return import SourceStack
from a3c_ptf.sources import default_source_paths, load_source
from envs.tasks import make_task
from sources import primitives


@pytest.mark.parametrize("domain, task", [("pinball", "pinball-g"), ("grid", "grid-g")])
def test_a_primitive_gives_its_action_in_every_state_and_stacks_with_the_sources(tmp_path, domain,
                                                                               task):
    paths = primitives.write_primitives(domain, tmp_path)
    env = make_task(task)
    prims = [load_source(p, env) for p in paths]
    obs = torch.as_tensor(np.stack([env.observation_space.sample() for _ in range(5)]))
    for p, action in zip(prims, primitives.primitive_actions(env.action_space)):
        params = p.actor.dist_params(obs)
        if domain == "grid":
            probs = params[0]
            assert torch.allclose(probs[:, action], torch.full((5,), 1 - primitives.EPSILON))
        else:
            mean, std = params
            assert torch.allclose(mean, torch.as_tensor(action).expand(5, 2) * 0.9, atol=1e-6)
            assert torch.allclose(std, torch.full((5, 2), primitives.STD), atol=1e-6)
    shipped = [load_source(p, env) for p in default_source_paths(domain)]
    stack = SourceStack(shipped + prims)
    assert stack.stacked  # the shipped sources' architecture: one batched evaluation
    out = stack(obs)
    alone = prims[-1].actor.dist_params(obs)
    assert torch.allclose(out[0][:, -1], alone[0], atol=1e-6)


def test_the_shipped_primitive_files_are_what_the_script_writes(tmp_path):
    for domain in ("grid", "pinball"):
        for path in primitives.write_primitives(domain, tmp_path):
            shipped = torch.load(primitives.OUT / path.name, weights_only=True)
            fresh = torch.load(path, weights_only=True)
            assert shipped["architecture"] == fresh["architecture"]
            assert all(torch.equal(shipped["actor"][k], fresh["actor"][k]) for k in fresh["actor"])
