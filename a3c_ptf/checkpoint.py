"""Atomic checkpoints and safe loading (docs/RELIABILITY.md).

A checkpoint is written to a temporary file in the same folder, flushed to disk, then renamed
over the old one, so a crash at any moment leaves either the old or the new file, never half of
one. The previous checkpoint is kept as ``*.prev`` so a file damaged later still has a fallback.
Loading uses ``torch.load(weights_only=True)``: tensors, numbers, strings, lists and dicts only,
never code from the file.
"""
from __future__ import annotations

import os
import pickle
import stat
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
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError):  # name the file the user knows, not the temp file
            e.filename = str(path)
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


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    line = text.splitlines()[0] if text else "empty"
    return line if len(line) <= 200 else line[:197] + "..."


def _not_a_regular_file(path: Path) -> str | None:
    """Why ``path`` cannot be read as a file (folder, link loop, device, ...), or None."""
    try:
        st = path.stat()
    except OSError as e:  # ELOOP for a symlink loop, ENOENT, EACCES on a parent folder, ...
        return "no such file" if isinstance(e, FileNotFoundError) else \
            f"cannot be read ({os.strerror(e.errno) if e.errno else type(e).__name__})"
    if stat.S_ISDIR(st.st_mode):
        return "is a folder, not a file"
    if not stat.S_ISREG(st.st_mode):  # a FIFO or a device would block or never end
        return "is not a regular file"
    if st.st_size == 0:
        return "is empty"
    return None


def _check_zip(path: Path) -> None:
    """Check every member's CRC: torch's reader does not, so a flipped bit in the weights
    would otherwise load as a quietly different policy."""
    with zipfile.ZipFile(path) as z:
        bad = z.testzip()
    if bad is not None:
        raise LoadError(f"{path}: not a readable checkpoint (checksum mismatch in {bad}: the file "
                        f"is corrupt)")


def load_safe(path: str | os.PathLike) -> dict:
    """Load a file saved by :func:`save_atomic` without running any code from it.

    Anything wrong with the file is a :class:`LoadError` of one line (launch.py prints it and
    exits 2): the file comes from outside, and what a damaged one makes the unpickler trip
    over (IndexError, AttributeError, MemoryError, ...) says nothing useful to the user.
    """
    path = Path(path)
    why = _not_a_regular_file(path)
    if why is not None:
        raise LoadError(f"{path}: {why}")
    try:
        if zipfile.is_zipfile(path):  # torch.save's format; older torch files are not zips
            _check_zip(path)
        else:
            with open(path, "rb") as f:
                head = f.read(4)
            if head == b"PK\x03\x04":  # torch's own message would be miniz internals
                raise LoadError(f"{path}: not a readable checkpoint (truncated: it begins like a "
                                f"torch.save file but its end is missing)")
        with warnings.catch_warnings():  # e.g. "pickle protocol 4": noise beside our one line
            warnings.simplefilter("ignore")
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except LoadError:
        raise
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
    except MemoryError:
        raise LoadError(f"{path}: not a readable checkpoint (it declares more data than fits "
                        f"in memory)") from None
    except Exception as e:  # noqa: BLE001  (see the docstring)
        raise LoadError(f"{path}: not a readable checkpoint ({type(e).__name__}: "
                        f"{_first_line(e)})") from None
    if not isinstance(obj, dict):
        raise LoadError(f"{path}: expected a dict of tensors and values, got {type(obj).__name__}")
    return obj


def tensor_dict_problem(d, finite: bool = True) -> str | None:
    """Why ``d`` is not a dict of name -> finite floating-point tensor, or None."""
    if not isinstance(d, dict):
        return f"a {type(d).__name__} instead of a dict of tensors"
    for k, v in d.items():
        if not isinstance(k, str):
            return f"a key {k!r} that is not a name"
        if not isinstance(v, torch.Tensor):
            return f"{k} is a {type(v).__name__}, not a tensor"
        if not v.is_floating_point():
            return f"{k} has dtype {v.dtype}, not floating point"
        if finite and not bool(torch.isfinite(v).all()):
            return f"{k} holds NaN or inf"
    return None


def check_fits(make_module, state: dict, path, what: str) -> None:
    """A LoadError unless ``state`` has exactly the names, shapes and dtypes of the module
    ``make_module()`` builds. The module is built on the meta device first: a file declaring
    a huge architecture must not make us allocate it."""
    try:
        with torch.device("meta"):
            module = make_module()
        want = {k: (tuple(v.shape), v.dtype) for k, v in module.state_dict().items()}
    except Exception as e:  # noqa: BLE001  (an architecture no module can have)
        raise LoadError(f"{path}: its {what} cannot be built ({type(e).__name__}: "
                        f"{_first_line(e)})") from None
    have = {k: (tuple(v.shape), v.dtype) for k, v in state.items()}
    for k in sorted(set(want) | set(have)):
        if want.get(k) != have.get(k):
            w, h = want.get(k), have.get(k)
            detail = (f"no {k}" if h is None else f"unexpected {k}" if w is None else
                      f"{k} is {list(h[0])} {h[1]}, expected {list(w[0])} {w[1]}")
            raise LoadError(f"{path}: its {what} does not fit the network ({detail})")


def _config_problem(d) -> str | None:
    """Why ``d`` cannot be a saved :class:`Config`, or None (values are checked later)."""
    from dataclasses import fields

    from a3c_ptf.config import Config

    if not isinstance(d, dict):
        return f"config is a {type(d).__name__}, not a dict"
    allowed = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,),
               "None": (type(None),), "list[str]": (list,)}
    for f in fields(Config):
        if f.name not in d:
            continue
        v = d[f.name]
        parts = [part.strip() for part in str(f.type).split("|")]
        if not all(part in allowed for part in parts):
            continue  # a type this check does not know: left to the code that uses the field
        kinds = tuple(t for part in parts for t in allowed[part])
        if isinstance(v, bool) and bool not in kinds or not isinstance(v, kinds) or \
                isinstance(v, list) and not all(isinstance(x, str) for x in v):
            return f"config {f.name} is {v!r}, expected {f.type}"
    return None


def _counters_problem(d) -> str | None:
    if not isinstance(d, dict):
        return f"counters is a {type(d).__name__}, not a dict"
    for k, v in d.items():  # some counters use -1 for "not yet"
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, int):
            return f"counter {k!r:.40} is {v!r:.40}, expected a whole number"
    steps = d.get("env_steps")
    return None if isinstance(steps, int) and steps >= 0 else \
        f"counter env_steps is {steps!r:.40}, expected a whole number ≥ 0"


def _optimizer_problem(d) -> str | None:
    if not isinstance(d, dict) or not isinstance(d.get("state"), dict) or \
            not isinstance(d.get("param_groups"), list):
        return "optimizer is not a dict with 'state' and 'param_groups'"
    for i, st in d["state"].items():
        why = tensor_dict_problem(st)
        if why:
            return f"optimizer state {i}: {why}"
    if not all(isinstance(g, dict) and isinstance(g.get("params"), list)
               for g in d["param_groups"]):
        return "optimizer param_groups are not dicts with a 'params' list"
    params = {i for g in d["param_groups"] for i in g["params"]}
    stray = [i for i in d["state"] if i not in params]
    if stray:  # torch would drop it without a word: the file is not what was saved
        return f"optimizer state for parameter {stray[0]!r:.20}, which no param_group has"
    return None


def check_checkpoint(obj: dict, path: Path) -> dict:
    """A LoadError unless ``obj`` is one of this project's run checkpoints.

    Types are checked here, before anything is built from them, so that a damaged file is
    one line and not an error deep inside the code that uses it."""
    if obj.get("format") != CHECKPOINT_FORMAT:
        raise LoadError(f"{path}: not a run checkpoint (format {obj.get('format')!r:.80}, "
                        f"expected {CHECKPOINT_FORMAT!r})")
    missing = [k for k in CHECKPOINT_KEYS if k not in obj]
    if missing:
        raise LoadError(f"{path}: incomplete checkpoint (no {', '.join(missing)})")
    from a3c_ptf.sources import space_problem

    problems = [_config_problem(obj["config"]),
                *(f"{k}: {why}" for k in ("actor", "critic")
                  if (why := tensor_dict_problem(obj[k]))),
                _optimizer_problem(obj["optimizer"]),
                _counters_problem(obj["counters"])]
    if obj.get("option_network") is not None:
        why = tensor_dict_problem(obj["option_network"])
        problems.append(why and f"option_network: {why}")
    for what in ("observation_space", "action_space"):
        if obj.get(what) is not None:
            why = space_problem(obj[what])
            problems.append(why and f"{what}: {why}")
    paths = obj.get("source_paths", [])
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        problems.append("source_paths is not a list of file names")
    why = next((p for p in problems if p), None)
    if why:
        raise LoadError(f"{path}: malformed checkpoint ({why:.300})")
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
