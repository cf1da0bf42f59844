"""Where the shipped source policies live: paths only, free of torch, so that ``launch.py``
resolves a preset's sources (pinball's default) before it imports torch (docs/DESIGN.md)."""
from __future__ import annotations

from pathlib import Path

#: Where the project's own trained source policies live, one file per source task.
SOURCES_DIR = Path(__file__).resolve().parent.parent / "sources"


#: Deep-CAPS's primitive policies as source files (``sources/primitives.py`` writes them to
#: ``sources/primitive/<domain>-<name>.pt``): the pushes in ``primitive_actions``' order for
#: Box(2,) (+e1, +e2, −e1, −e2, 0), and the grid's moves (envs/gridworld.py ACTIONS: 0: y−1,
#: 1: x−1, 2: y+1, 3: x+1).
PRIMITIVE_NAMES = {"pinball": ("x+", "y+", "x-", "y-", "null"),
                   "reacher": ("d1+", "d2+", "d1-", "d2-", "null"),
                   "grid": ("y-", "x-", "y+", "x+")}


def primitive_source_paths(domain: str) -> list[Path]:
    """A domain's primitive policies as source files (one fixed action each)."""
    return [SOURCES_DIR / "primitive" / f"{domain}-{name}.pt" for name in PRIMITIVE_NAMES[domain]]


def default_source_paths(domain: str) -> list[Path]:
    """The shipped sources of a domain (grid G1–G4, pinball G1–G3, reacher R1–R4)."""
    from envs.tasks import SOURCE_TASKS

    if domain not in SOURCE_TASKS:
        raise ValueError(f"no shipped sources for {domain!r}; pass --sources FILE [FILE ...]")
    return [SOURCES_DIR / f"{name}.pt" for name in SOURCE_TASKS[domain]]
