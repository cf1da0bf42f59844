"""Atomic checkpoints and safe loading (SPEC §7, issue "Reliability").

A checkpoint is written to a temporary file in the same folder, flushed to disk, then renamed
over the old one, so a crash at any moment leaves either the old or the new file, never half of
one. The previous checkpoint is kept as ``*.prev`` so a file damaged later still has a fallback.
Loading uses ``torch.load(weights_only=True)``: tensors, numbers, strings, lists and dicts only,
never code from the file.
"""
from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from pathlib import Path

import torch

CHECKPOINT_NAME = "checkpoint.pt"


class LoadError(ValueError):
    """A file that is missing, corrupt, not ours, or refuses to load safely."""


def save_atomic(obj, path: str | os.PathLike, keep_previous: bool = False) -> Path:
    """``torch.save`` through a temp file + rename; optionally keep the old file as ``.prev``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and path.exists():
            os.replace(path, path.with_name(path.name + ".prev"))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_safe(path: str | os.PathLike) -> dict:
    """Load a file saved by :func:`save_atomic` without running any code from it."""
    path = Path(path)
    if not path.is_file():
        raise LoadError(f"{path}: no such file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise LoadError(f"{path}: refused to load (it holds more than plain data: {first})") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        raise LoadError(f"{path}: not a readable checkpoint ({type(e).__name__}: "
                        f"{str(e).strip().splitlines()[0] if str(e).strip() else 'empty'})") from None
    if not isinstance(obj, dict):
        raise LoadError(f"{path}: expected a dict of tensors and values, got {type(obj).__name__}")
    return obj


def load_checkpoint(run_dir_or_file: str | os.PathLike) -> tuple[dict, Path]:
    """The newest loadable checkpoint of a run folder (falling back to ``.prev``), and its path."""
    p = Path(run_dir_or_file)
    candidates = [p / CHECKPOINT_NAME, p / (CHECKPOINT_NAME + ".prev")] if p.is_dir() else [
        p, p.with_name(p.name + ".prev")]
    errors = []
    for c in candidates:
        if not c.exists():
            continue
        try:
            return load_safe(c), c
        except LoadError as e:
            errors.append(str(e))
    if not errors:
        raise LoadError(f"{p}: no checkpoint found (looked for {', '.join(map(str, candidates))})")
    raise LoadError("; ".join(errors))
