"""Atomic checkpoints, the ``.prev`` fallback, and loading that never runs code from a file."""
from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import a3c_ptf.checkpoint as checkpoint
from a3c_ptf.checkpoint import (CHECKPOINT_FORMAT, LoadError, load_checkpoint, load_safe,
                                save_atomic)
from a3c_ptf.networks import Actor
from a3c_ptf.sources import load_source, save_source
from envs.tasks import make_task

ROOT = Path(__file__).resolve().parent.parent


def _state(step: int) -> dict:
    return {"format": CHECKPOINT_FORMAT, "config": {}, "actor": {"w": torch.full((3,), float(step))},
            "critic": {}, "optimizer": {"state": {}, "param_groups": []},
            "counters": {"env_steps": step}}


class Evil:
    """A pickle that creates a file when it is unpickled."""

    def __init__(self, target: Path):
        self.target = str(target)

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def _evil_files(folder: Path) -> tuple[Path, list[Path]]:
    """The same payload as torch.save would write it and as a plain pickle file."""
    target = folder / "PWNED"
    as_torch, as_pickle = folder / "evil_torch.pt", folder / "evil_pickle.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "actor": Evil(target)}, as_torch)
    as_pickle.write_bytes(pickle.dumps(Evil(target)))
    return target, [as_torch, as_pickle]


def test_save_atomic_keeps_the_previous_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_atomic(_state(1), path, keep_previous=True)
    save_atomic(_state(2), path, keep_previous=True)
    assert load_safe(path)["counters"]["env_steps"] == 2
    assert load_safe(tmp_path / "checkpoint.pt.prev")["counters"]["env_steps"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "checkpoint.pt.prev"]
    assert path.stat().st_mode & 0o044  # readable by others (mkstemp alone gives 0600)


def test_a_crash_while_saving_leaves_the_old_checkpoint_untouched(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_atomic(_state(1), path, keep_previous=True)
    before = path.read_bytes()

    def dies_halfway(obj, f):
        f.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt  # the process is being stopped in the middle of the write

    monkeypatch.setattr(checkpoint.torch, "save", dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        save_atomic(_state(2), path, keep_previous=True)
    assert path.read_bytes() == before and not (tmp_path / "checkpoint.pt.prev").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_a_truncated_checkpoint_is_rejected_and_prev_is_used(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_atomic(_state(1), path, keep_previous=True)
    save_atomic(_state(2), path, keep_previous=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    skipped = []
    state, used = load_checkpoint(tmp_path, on_skip=skipped.append)
    assert used.name == "checkpoint.pt.prev" and state["counters"]["env_steps"] == 1
    assert len(skipped) == 1 and "not a readable checkpoint" in skipped[0]
    # Both damaged: one line saying so, no traceback.
    prev = tmp_path / "checkpoint.pt.prev"
    prev.write_bytes(prev.read_bytes()[:100])
    with pytest.raises(LoadError) as e:
        load_checkpoint(tmp_path)
    assert "\n" not in str(e.value) and "checkpoint.pt.prev" in str(e.value)


def test_a_file_that_is_not_a_checkpoint_is_not_resumed(tmp_path):
    save_atomic({"format": "a3c_ptf.source/1", "actor": {}}, tmp_path / "checkpoint.pt")
    with pytest.raises(LoadError, match="not a run checkpoint"):
        load_checkpoint(tmp_path)
    save_atomic({**_state(3), "format": CHECKPOINT_FORMAT}, tmp_path / "x.pt")
    state = load_safe(tmp_path / "x.pt")
    del state["optimizer"]
    save_atomic(state, tmp_path / "x.pt")
    with pytest.raises(LoadError, match="incomplete checkpoint .no optimizer"):
        load_checkpoint(tmp_path / "x.pt")
    with pytest.raises(LoadError, match="no such run folder"):
        load_checkpoint(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LoadError, match="no checkpoint in this folder"):
        load_checkpoint(tmp_path / "empty")


def test_a_pickle_that_would_run_code_is_refused_and_never_runs(tmp_path):
    target, files = _evil_files(tmp_path)
    env = make_task("grid-gprime")
    for f in files:
        for load in (load_safe, load_checkpoint, lambda p: load_source(p, env)):
            with pytest.raises(LoadError) as e:
                load(f)
            assert "\n" not in str(e.value) and "weights_only" not in str(e.value)
            if f.name == "evil_torch.pt":  # the plain pickle already fails on its protocol
                assert "refused to load" in str(e.value) and "posix.system" in str(e.value)
    assert not target.exists()


def test_source_files_are_checked_against_the_env(tmp_path):
    grid = make_task("grid-gprime")
    path = tmp_path / "grid.pt"
    save_source(path, Actor(53, grid.action_space), grid.observation_space, grid.action_space,
                task="grid-G1", hidden=64, activation="relu")
    assert load_source(path, grid).actor.discrete
    with pytest.raises(ValueError) as e:
        load_source(path, make_task("pinball-gprime"))
    assert "observation space does not match" in str(e.value) and "\n" not in str(e.value)
    (tmp_path / "junk.pt").write_bytes(np.random.default_rng(0).bytes(500))
    for bad, why in ((tmp_path / "junk.pt", "not a readable checkpoint"),
                     (tmp_path / "none.pt", "no such file")):
        with pytest.raises(LoadError, match=why) as e:
            load_source(bad, grid)
        assert "\n" not in str(e.value)


def test_nothing_in_the_code_base_loads_a_file_with_pickle():
    """Files are read by torch.load(weights_only=True) only (docs/SOURCES.md). workers/channels.py
    unpickles messages between the run's own processes, as multiprocessing.Queue does."""
    allowed = {ROOT / "workers" / "channels.py"}
    files = [ROOT / "launch.py", *ROOT.glob("a3c_ptf/*.py"), *ROOT.glob("workers/*.py"),
             *ROOT.glob("envs/*.py"), *ROOT.glob("sources/*.py"), *ROOT.glob("benchmarks/*.py"),
             *ROOT.glob("experiments/**/*.py")]
    offenders = []
    for f in files:
        text = f.read_text()
        for call in re.finditer(r"torch\.load\(([^)]*)\)", text):
            if "weights_only=True" not in call.group(1):
                offenders.append(f"{f.name}: {call.group(0)}")
        if f not in allowed and re.search(r"pickle\.loads?\(|allow_pickle\s*=\s*True|"
                                          r"\bjoblib\.load|dill\.load", text):
            offenders.append(f"{f.name}: unpickles")
    assert not offenders, offenders


def test_a_source_files_std_bound_must_be_a_number(tmp_path):
    pinball = make_task("pinball-gprime")
    path = tmp_path / "p.pt"
    save_source(path, Actor(4, pinball.action_space, std_max=1.0), pinball.observation_space,
                pinball.action_space, task="pinball-G1", hidden=64, activation="relu")
    assert load_source(path, pinball).actor.std_max == 1.0
    obj = torch.load(path, weights_only=True)
    for bound in ("std_max", "std_min"):
        for bad in ("1", -1.0, float("nan"), True):
            good = dict(obj["architecture"])
            obj["architecture"][bound] = bad
            torch.save(obj, path)
            with pytest.raises(LoadError, match=bound) as e:
                load_source(path, pinball)
            assert "\n" not in str(e.value)
            obj["architecture"] = good
