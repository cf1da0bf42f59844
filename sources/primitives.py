#!/usr/bin/env python3
"""Primitive policies as source-policy files, so that PTF's options can include them.

  python sources/primitives.py grid pinball      # writes sources/primitive/<domain>-<name>.pt

Deep-CAPS's options are the sources and the primitive policies, one fixed action each
(``a3c_ptf/caps.py``, ``primitive_actions``); PTF's are the sources alone. A primitive here is an
actor of the domain's shipped-source architecture whose weights are all zero, so its output is
the same in every state:

- discrete (the grid): probability 1 − ε on its action, ε/(n − 1) on each other (ε = 0.03);
- continuous (pinball, reacher): a Gaussian with mean 0.9 × the primitive's action (tanh cannot
  reach ±1) and σ = 0.5 in every dimension. Its applicability mask (|a − μ| ≤ k·σ) is then
  "π's action lies within 0.5 of the push", and its cross-entropy pulls π's mean that way.

Passed with ``--sources`` beside the shipped sources, the option learner can compose them
(a source's route, then a push), as Deep-CAPS does when it executes them (docs/TRANSFER.md,
round 5). Files are small and deterministic: regenerating them gives the same numbers.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from a3c_ptf.caps import primitive_actions  # noqa: E402
from a3c_ptf.networks import MIN_STD  # noqa: E402
from a3c_ptf.sources import (PRIMITIVE_NAMES, default_source_paths, load_source,  # noqa: E402
                             save_source)
from envs.tasks import SOURCE_TASKS, get_task  # noqa: E402

#: Probability mass a discrete primitive leaves to the other actions.
EPSILON = 0.03
#: A continuous primitive's mean, as a share of its push, and its σ.
MEAN_SCALE, STD = 0.9, 0.5
OUT = ROOT / "sources" / "primitive"


def primitive_actor(template, action_space, action) -> torch.nn.Module:
    """An actor shaped as ``template`` with zero weights whose heads give ``action`` always."""
    actor = type(template)(template.obs_dim, action_space, hidden=_hidden(template),
                           activation=template.activation)
    with torch.no_grad():
        for p in actor.parameters():
            p.zero_()
        if actor.discrete:
            n = actor.action_dim
            probs = torch.full((n,), EPSILON / (n - 1))
            probs[int(action)] = 1.0 - EPSILON
            actor.logits_head.bias.copy_(probs.log())
        else:
            mean = torch.as_tensor(action, dtype=torch.float32) * MEAN_SCALE
            actor.mean_head.bias.copy_(torch.atanh(mean))
            actor.std_head.bias.fill_(math.log(math.expm1(STD - MIN_STD)))  # softplus⁻¹
    return actor


def _hidden(actor) -> tuple[int, ...]:
    return tuple(m.out_features for m in actor._linears)


def write_primitives(domain: str, out: Path = OUT) -> list[Path]:
    """The domain's primitives as source files in ``out``, named ``<domain>-<push>.pt``."""
    env = get_task(SOURCE_TASKS[domain][0]).make()
    template = load_source(default_source_paths(domain)[0], env).actor
    paths = []
    actions = primitive_actions(env.action_space)
    for name, action in zip(PRIMITIVE_NAMES[domain], actions, strict=True):
        actor = primitive_actor(template, env.action_space, action)
        paths.append(save_source(out / f"{domain}-{name}.pt", actor, env.observation_space,
                                 env.action_space, task=f"primitive {name}",
                                 hidden=_hidden(template), activation=template.activation))
    env.close()
    return paths


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("domains", nargs="+", choices=sorted(SOURCE_TASKS))
    p.add_argument("--out", type=Path, default=OUT, help="folder of the files")
    ns = p.parse_args()
    for domain in ns.domains:
        for path in write_primitives(domain, ns.out):
            print(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
