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
import warnings
import zipfile
from pathlib import Path

import torch

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_FORMAT = "a3c_ptf.checkpoint/1"
#: What a run checkpoint must hold to be resumed.
CHECKPOINT_KEYS = ("config", "actor", "critic", "optimizer", "counters")


class LoadError(ValueError):
    """A file that is missing, corrupt, not ours, or refuses to load safely."""


def save_atomic(obj, path: str | os.PathLike, keep_previous: bool = False) -> Path:
    """``torch.save`` through a temp file + rename; optionally keep the old file as ``.prev``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp's 0600 would hide shipped files from others
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())  # the bytes are on disk before the name points at them
        if keep_previous and path.exists():
            # Between these two renames only .prev exists, which load_checkpoint falls back to.
            os.replace(path, path.with_name(path.name + ".prev"))
        os.replace(tmp, path)
        _fsync_dir(path.parent)  # and the renames themselves survive a power cut
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some file systems do not open folders; the data itself is synced
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def load_safe(path: str | os.PathLike) -> dict:
    """Load a file saved by :func:`save_atomic` without running any code from it."""
    path = Path(path)
    if not path.is_file():
        raise LoadError(f"{path}: no such file")
    try:
        with warnings.catch_warnings():  # e.g. "pickle protocol 4": noise beside our one line
            warnings.simplefilter("ignore")
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        # torch's text starts by suggesting weights_only=False, the one thing not to do here;
        # show only the line that says what the file asked for.
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        code = next((ln for ln in lines if "GLOBAL" in ln), None)
        if code is not None:
            raise LoadError(f"{path}: refused to load: it holds more than tensors and plain "
                            f"values, and loading it could run code ({code.rstrip('.')})") from None
        raise LoadError(f"{path}: not a readable checkpoint (a pickle that the safe loader "
                        f"cannot read: corrupt, or not written by torch.save)") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        raise LoadError(f"{path}: not a readable checkpoint ({type(e).__name__}: "
                        f"{str(e).strip().splitlines()[0] if str(e).strip() else 'empty'})") from None
    if not isinstance(obj, dict):
        raise LoadError(f"{path}: expected a dict of tensors and values, got {type(obj).__name__}")
    return obj


def check_checkpoint(obj: dict, path: Path) -> dict:
    """A LoadError unless ``obj`` is one of this project's run checkpoints."""
    if obj.get("format") != CHECKPOINT_FORMAT:
        raise LoadError(f"{path}: not a run checkpoint (format {obj.get('format')!r}, "
                        f"expected {CHECKPOINT_FORMAT!r})")
    missing = [k for k in CHECKPOINT_KEYS if k not in obj]
    if missing:
        raise LoadError(f"{path}: incomplete checkpoint (no {', '.join(missing)})")
    return obj


def load_checkpoint(run_dir_or_file: str | os.PathLike, on_skip=None) -> tuple[dict, Path]:
    """The newest complete checkpoint of a run folder (falling back to ``.prev``), and its path.

    A file that is truncated, corrupt, refuses to load safely or is not a checkpoint is
    skipped (``on_skip(reason)`` is told why) in favour of the previous one.
    """
    p = Path(run_dir_or_file)
    if not p.exists() and not p.with_name(p.name + ".prev").exists():
        raise LoadError(f"{p}: no such run folder or checkpoint file")
    candidates = [p / CHECKPOINT_NAME, p / (CHECKPOINT_NAME + ".prev")] if p.is_dir() else [
        p, p.with_name(p.name + ".prev")]
    errors = []
    for c in candidates:
        if not c.exists():
            continue
        try:
            return check_checkpoint(load_safe(c), c), c
        except LoadError as e:
            errors.append(str(e))
            if on_skip is not None:
                on_skip(str(e))
    if not errors:
        raise LoadError(f"{p}: no checkpoint in this folder (looked for {CHECKPOINT_NAME} and "
                        f"{CHECKPOINT_NAME}.prev)")
    raise LoadError("; ".join(errors))
