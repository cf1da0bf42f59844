"""Malformed files given to --sources, --evaluate and --resume: one line each, never a traceback,
never code from the file (docs/RELIABILITY.md, "Bad files and failing disks").

Several hundred files are built from a real shipped source and a real run checkpoint: random
truncations and bit flips, valid pickles with wrong contents, and other kinds of file. The bulk
goes through ``launch.main`` in-process (the path the command takes, with training and episodes
stubbed out so that an accepted file is seen, not run); a sample goes through the real command.
"""
from __future__ import annotations

import copy
import errno
import io
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

import launch
import workers.evaluator as evaluator
import workers.supervisor as supervisor
from a3c_ptf.config import Config

ROOT = Path(__file__).resolve().parent.parent
SOURCE = ROOT / "sources" / "grid-G1.pt"
SEED = 17


class Accepted(Exception):
    """Raised where a file that loaded would start training or episodes."""


class Evil:
    """Unpickling it would create ``target`` (a GLOBAL + REDUCE of os.system)."""

    def __init__(self, target: Path):
        self.target = str(target)

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


class EvilEval:
    """The same through builtins.eval, another callable an unpickler could be asked for."""

    def __init__(self, target: Path):
        self.target = str(target)

    def __reduce__(self):
        return (eval, (f"open({self.target!r}, 'w').close()",))


def _make_checkpoint(folder: Path) -> Path:
    """A run checkpoint written by the supervisor itself (no child process is started)."""
    sup = supervisor.Supervisor(Config(algo="a3c", task="grid-G1", workers=1,
                                       logdir=str(folder), run_name="real"), quiet=True)
    try:
        return sup.checkpoint()
    finally:
        sup.board.close()


def _save(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _rezip(data: bytes, edit) -> bytes:
    """The torch zip ``data`` with ``data.pkl`` replaced by ``edit(data.pkl)`` (valid CRCs)."""
    zin = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        for info in zin.infolist():
            body = zin.read(info.filename)
            z.writestr(info.filename, edit(body) if info.filename.endswith("data.pkl") else body)
    return out.getvalue()


def _tensor_mutations(name: str, d: dict) -> list[tuple[str, object]]:
    """Broken versions of a dict of tensors (the actor, critic, ...)."""
    keys = sorted(d)
    k = keys[0]
    out = [(f"{name} is a list", list(d.values())), (f"{name} is a tensor", d[k]),
           (f"{name} is None", None), (f"{name} is a string", "weights"),
           (f"{name} empty", {}), (f"{name} extra key", {**d, "extra.weight": torch.zeros(2)}),
           (f"{name} int key", {**d, 3: d[k]})]
    for key in keys:
        v = d[key]
        out += [(f"{name} missing {key}", {x: d[x] for x in keys if x != key}),
                (f"{name} {key} wrong shape", {**d, key: torch.zeros(*v.shape, 2)}),
                (f"{name} {key} int64", {**d, key: v.to(torch.int64)}),
                (f"{name} {key} float64", {**d, key: v.double()}),
                (f"{name} {key} NaN", {**d, key: torch.full_like(v, float("nan"))}),
                (f"{name} {key} inf", {**d, key: v.clone().fill_(float("inf"))}),
                (f"{name} {key} is a list", {**d, key: v.tolist()})]
    for key in keys[:2]:
        v = d[key]
        out += [(f"{name} {key} bool", {**d, key: v > 0}),
                (f"{name} {key} float16", {**d, key: v.half()}),
                (f"{name} {key} transposed", {**d, key: v.reshape(-1, 1) if v.dim() == 1
                                               else v.t().contiguous()})]
    return out


def _space_mutations(name: str, desc: dict) -> list[tuple[str, object]]:
    out = [(f"{name} is a list", [desc]), (f"{name} is None", None),
           (f"{name} unknown type", {**desc, "type": "Tuple"}),
           (f"{name} type missing", {k: v for k, v in desc.items() if k != "type"})]
    if desc["type"] == "Discrete":
        out += [(f"{name} n a string", {**desc, "n": "4"}), (f"{name} n negative", {**desc, "n": -1}),
                (f"{name} n huge", {**desc, "n": 10**12}), (f"{name} n float", {**desc, "n": 4.5})]
    else:
        out += [(f"{name} shape a string", {**desc, "shape": "53"}),
                (f"{name} huge shape", {**desc, "shape": [10**9]}),
                (f"{name} shape zero", {**desc, "shape": [0]}),
                (f"{name} low too short", {**desc, "low": desc["low"][:-1]}),
                (f"{name} low strings", {**desc, "low": ["a"] * len(desc["low"])}),
                (f"{name} no high", {k: v for k, v in desc.items() if k != "high"}),
                (f"{name} other shape", {**desc, "shape": [desc["shape"][0] + 1],
                                          "low": desc["low"] + [0.0],
                                          "high": desc["high"] + [1.0]})]
    return out


def _source_mutations(src: dict, marker: Path) -> list[tuple[str, object]]:
    muts = [(f"no {k}", {x: v for x, v in src.items() if x != k})
            for k in ("format", "observation_space", "action_space", "architecture", "actor")]
    muts += [("format 7", {**src, "format": 7}), ("format None", {**src, "format": None}),
             ("checkpoint format", {**src, "format": "a3c_ptf.checkpoint/1"}),
             ("task a number", {**src, "task": 5}),
             ("architecture a list", {**src, "architecture": [64, 64]}),
             ("hidden a string", {**src, "architecture": {**src["architecture"], "hidden": "64"}}),
             ("hidden floats", {**src, "architecture": {**src["architecture"],
                                                         "hidden": [64.5, 64]}}),
             ("hidden negative", {**src, "architecture": {**src["architecture"],
                                                           "hidden": [-64, 64]}}),
             ("hidden huge", {**src, "architecture": {**src["architecture"],
                                                       "hidden": [10**9, 10**9]}}),
             ("hidden other", {**src, "architecture": {**src["architecture"], "hidden": [32, 32]}}),
             ("activation unknown", {**src, "architecture": {**src["architecture"],
                                                              "activation": "gelu"}}),
             ("activation a number", {**src, "architecture": {**src["architecture"],
                                                               "activation": 3}}),
             ("evil actor", {**src, "actor": Evil(marker)}),
             ("evil task", {**src, "task": EvilEval(marker)}),
             ("a list", [src]), ("a tensor", torch.zeros(3)), ("a number", 42), ("a string", "hi")]
    muts += [(why, {**src, "actor": d}) for why, d in _tensor_mutations("actor", src["actor"])]
    for k in ("observation_space", "action_space"):
        muts += [(f"{k}: {why}", {**src, k: d}) for why, d in _space_mutations(k, src[k])]
    return muts


def _checkpoint_mutations(ck: dict, marker: Path) -> list[tuple[str, object, tuple]]:
    """(what, object, entries it must fail in): every mutation fails in --resume and --evaluate
    unless it names fewer (a saved task only matters to a resume, which rebuilds its env)."""
    both = ("resume", "evaluate")
    cfg = ck["config"]
    muts = [(f"no {k}", {x: v for x, v in ck.items() if x != k}, both)
            for k in ("format", "config", "actor")]
    muts += [(f"no {k}", {x: v for x, v in ck.items() if x != k}, ("resume",))
             for k in ("critic", "optimizer", "counters")]
    muts += [(why, obj, both) for why, obj in [
        ("format 7", {**ck, "format": 7}), ("source format", {**ck, "format": "a3c_ptf.source/1"}),
        ("config a list", {**ck, "config": list(cfg.items())}),
        ("config a string", {**ck, "config": "algo=a3c"}),
        ("config hidden a string", {**ck, "config": {**cfg, "hidden": "64"}}),
        ("config hidden huge", {**ck, "config": {**cfg, "hidden": 10**9}}),
        ("config hidden other", {**ck, "config": {**cfg, "hidden": 32}}),
        ("config activation unknown", {**ck, "config": {**cfg, "activation": "gelu"}}),
        ("config activation a number", {**ck, "config": {**cfg, "activation": 1}}),
        ("config workers a string", {**ck, "config": {**cfg, "workers": "two"}}),
        ("config lr a string", {**ck, "config": {**cfg, "lr": "fast"}}),
        ("config lr a list", {**ck, "config": {**cfg, "lr": [0.1]}}),
        ("config algo a number", {**ck, "config": {**cfg, "algo": 3}}),
        ("config sources a string", {**ck, "config": {**cfg, "sources": "a.pt"}}),
        ("config sources numbers", {**ck, "config": {**cfg, "sources": [1, 2]}}),
        ("config double_max a string", {**ck, "config": {**cfg, "double_max": "yes"}}),
        ("evil config", {**ck, "config": {**cfg, "seed": Evil(marker)}}),
        ("evil counters", {**ck, "counters": EvilEval(marker)}),
        ("a list", [ck]), ("a tensor", torch.zeros(2)), ("None", None),
        ("observation_space a list", {**ck, "observation_space": [1]}),
        ("observation_space huge", {**ck, "observation_space": {"type": "Box",
                                                                 "shape": [10**9]}}),
        ("action_space n a string", {**ck, "action_space": {"type": "Discrete", "n": "4"}}),
        ("source_paths a number", {**ck, "source_paths": 5}),
    ]]
    muts += [(why, obj, ("resume",)) for why, obj in [
        ("config task unknown", {**ck, "config": {**cfg, "task": "grid-Z"}}),
        ("config workers 0", {**ck, "config": {**cfg, "workers": 0}}),
        ("config lr negative", {**ck, "config": {**cfg, "lr": -1.0}}),
        ("config algo unknown", {**ck, "config": {**cfg, "algo": "dqn"}}),
        ("optimizer a list", {**ck, "optimizer": [1, 2]}),
        ("optimizer no state", {**ck, "optimizer": {"param_groups":
                                                    ck["optimizer"]["param_groups"]}}),
        ("optimizer state NaN", {**ck, "optimizer": {**ck["optimizer"], "state": {
            i: {k: torch.full_like(v, float("nan")) for k, v in st.items()}
            for i, st in ck["optimizer"]["state"].items()}}}),
        ("optimizer groups wrong", {**ck, "optimizer": {**ck["optimizer"],
                                                        "param_groups": [{"params": [0]}]}}),
        ("optimizer groups not dicts", {**ck, "optimizer": {**ck["optimizer"],
                                                            "param_groups": [3]}}),
        ("optimizer state of a missing param", {**ck, "optimizer": {**ck["optimizer"], "state": {
            **ck["optimizer"]["state"], 999: {"step": torch.zeros(())}}}}),
        ("counters a list", {**ck, "counters": [0]}),
        ("counters env_steps a string", {**ck, "counters": {**ck["counters"], "env_steps": "10"}}),
        ("counters env_steps negative", {**ck, "counters": {**ck["counters"], "env_steps": -1}}),
        ("counters env_steps a float", {**ck, "counters": {**ck["counters"], "env_steps": 1.5}}),
        ("counters no env_steps", {**ck, "counters": {k: v for k, v in ck["counters"].items()
                                                      if k != "env_steps"}}),
        ("option_network a list", {**ck, "option_network": [1]}),
    ]]
    muts += [(why, {**ck, "actor": d}, both) for why, d in _tensor_mutations("actor", ck["actor"])]
    muts += [(why, {**ck, "critic": d}, ("resume",))
             for why, d in _tensor_mutations("critic", ck["critic"])[:12]]
    return muts


def _huge_tensor(data: bytes) -> bytes:
    """A tensor that declares 2**31 - 1 rows over the storage of 64 (the pickle's size tuple)."""
    def edit(pkl: bytes) -> bytes:
        assert pkl.count(b"K@K5") == 1, "the first layer's size (64, 53) as two BININT1"
        return pkl.replace(b"K@K5", b"J\xff\xff\xff\x7fK5")
    return _rezip(data, edit)


def _byte_cases(name: str, data: bytes, rng) -> list[tuple[str, bytes]]:
    cases = [(f"{name} truncated at {n}", data[:n])
             for n in sorted(rng.choice(np.arange(1, len(data)), 40, replace=False))]
    for off in rng.choice(len(data), 40, replace=False):
        flipped = bytearray(data)
        bit = int(rng.integers(8))
        flipped[off] ^= 1 << bit
        cases.append((f"{name} bit {bit} of byte {off} flipped", bytes(flipped)))
    cases.append((f"{name} with a zip member removed", _rezip_without(data, "data/0")))
    cases.append((f"{name} with random bytes after the header", data[:200] +
                  rng.bytes(len(data) - 200)))
    return cases


def _rezip_without(data: bytes, member: str) -> bytes:
    zin = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        for info in zin.infolist():
            if not info.filename.endswith(member):
                z.writestr(info.filename, zin.read(info.filename))
    return out.getvalue()


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and \
            bool((a == b).all())
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return a == b


def _other_kinds(folder: Path, marker: Path) -> list[tuple[str, Path]]:
    """Files that are not torch files at all, or not files."""
    out = []

    def write(name: str, data: bytes) -> None:
        (folder / name).write_bytes(data)
        out.append((name, folder / name))

    write("passwd.txt", b"root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/bin/sh\n")
    write("empty.pt", b"")
    write("json.pt", b'{"format": "a3c_ptf.source/1", "actor": {}}')
    write("random.pt", np.random.default_rng(SEED).bytes(4096))
    write("zero_bytes.pt", b"\0" * 1000)
    write("plain_pickle_dict.pt", pickle.dumps({"format": "a3c_ptf.source/1"}, protocol=2))
    write("evil_pickle.pt", pickle.dumps(Evil(marker)))
    write("evil_eval_pickle.pt", pickle.dumps(EvilEval(marker), protocol=2))
    write("evil_torch.pt", _save({"format": "a3c_ptf.source/1", "actor": Evil(marker)}))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("readme.txt", "not a checkpoint")
    write("other.zip", buf.getvalue())
    (folder / "a_folder.pt").mkdir()
    out.append(("a folder", folder / "a_folder.pt"))
    loop = folder / "loop.pt"
    loop.symlink_to(folder / "loop2.pt")
    (folder / "loop2.pt").symlink_to(loop)
    out.append(("a symlink loop", loop))
    (folder / "dangling.pt").symlink_to(folder / "nowhere.pt")
    out.append(("a dangling symlink", folder / "dangling.pt"))
    os.mkfifo(folder / "fifo.pt")
    out.append(("a fifo", folder / "fifo.pt"))
    return out


def _stub_out_running(monkeypatch) -> None:
    """An accepted file reaches training or episodes: raise instead of running them."""
    def accept(*args, **kwargs):
        raise Accepted

    monkeypatch.setattr(supervisor, "MetricsBoard", accept)  # the last step of a run's setup
    monkeypatch.setattr(evaluator, "evaluate", accept)


def _argv(entry: str, path: Path, logdir: Path) -> list[str]:
    if entry == "sources":
        return ["--algo", "ptf-a3c", "--task", "grid-gprime", "--workers", "1",
                "--sources", str(path), "--logdir", str(logdir)]
    if entry == "evaluate":
        return ["--evaluate", str(path), "--task", "grid-G1", "--episodes", "1"]
    return ["--resume", str(path)]  # the saved config as it is


def test_malformed_files_are_one_line_and_never_run_code(tmp_path, monkeypatch, capsys):
    rng = np.random.default_rng(SEED)
    marker = tmp_path / "CODE_RAN"
    logdir = tmp_path / "runs"
    ck_path = _make_checkpoint(tmp_path)
    _stub_out_running(monkeypatch)
    source_bytes, ck_bytes = SOURCE.read_bytes(), ck_path.read_bytes()
    src = torch.load(SOURCE, weights_only=True)
    ck = torch.load(ck_path, weights_only=True)
    cases_dir = tmp_path / "cases"
    cases_dir.mkdir()

    # (what, file, entries, original or None): a byte-level change that leaves the content as
    # it was (a flipped bit in zip padding no reader looks at) is a harmless file, not a bad one.
    files = []

    def add(what: str, data: bytes, entries, original=None) -> None:
        path = cases_dir / f"case{len(files):04d}.pt"
        path.write_bytes(data)
        files.append((what, path, entries, original))

    for what, data in _byte_cases("source", source_bytes, rng):
        add(what, data, ("sources", "evaluate"), src)
    for what, data in _byte_cases("checkpoint", ck_bytes, rng):
        add(what, data, ("resume", "evaluate"), ck)
    add("source declaring a huge tensor", _huge_tensor(source_bytes), ("sources", "evaluate"))
    for what, obj in _source_mutations(copy.copy(src), marker):
        add(f"source: {what}", _save(obj), ("sources", "evaluate"))
    for what, obj, entries in _checkpoint_mutations(copy.copy(ck), marker):
        add(f"checkpoint: {what}", _save(obj), entries)
    if os.geteuid() != 0:  # root reads a mode-000 file all the same
        add("unreadable", source_bytes, ("sources", "evaluate", "resume"))
        files[-1][1].chmod(0)
    (tmp_path / "others").mkdir()
    for what, path in _other_kinds(tmp_path / "others", marker):
        files.append((what, path, ("sources", "evaluate", "resume"), None))

    # The harness sees an accepted file: the real ones are accepted by every entry.
    for entry, path in (("sources", SOURCE), ("evaluate", SOURCE), ("evaluate", ck_path),
                        ("resume", ck_path)):
        with pytest.raises(Accepted):
            launch.main(_argv(entry, path, logdir))
    capsys.readouterr()

    n, tracebacks, bad_output, accepted, harmless = 0, [], [], [], 0
    for what, path, entries, original in files:
        for entry in entries:
            try:
                code = launch.main(_argv(entry, path, logdir))
            except Accepted:
                if original is not None and _same(torch.load(path, weights_only=True), original):
                    harmless += 1
                    capsys.readouterr()
                    continue
                code = 0
            except BaseException as e:  # noqa: BLE001  (what the user would see as a traceback)
                tracebacks.append(f"--{entry} {what}: {type(e).__name__}: {e}")
                capsys.readouterr()
                continue
            n += 1
            err = capsys.readouterr().err
            if code == 0:
                accepted.append(f"--{entry} {what}")
            elif code != 2 or len(err.strip().splitlines()) != 1 or \
                    not err.startswith("error: ") or "Traceback" in err:
                bad_output.append(f"--{entry} {what}: exit {code}: {err!r}")
    print(f"\nfuzzed loaders: {n} malformed cases (+{harmless} harmless bit flips that load "
          f"unchanged): {len(tracebacks)} tracebacks, {len(bad_output)} not one line, "
          f"{len(accepted)} accepted, code executed: {marker.exists()}")
    assert not tracebacks, tracebacks[:10]
    assert not bad_output, bad_output[:10]
    assert not accepted, accepted[:10]
    assert not marker.exists(), "a file ran code while it was loaded"
    assert n >= 300


def test_the_real_command_prints_one_line_for_bad_files(tmp_path):
    """A sample through launch.py itself (no pytest, warnings as a user sees them)."""
    marker = tmp_path / "CODE_RAN"
    bad = {name: path for name, path in _other_kinds(tmp_path, marker)}
    src = torch.load(SOURCE, weights_only=True)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(SOURCE.read_bytes()[:5000])
    nan = tmp_path / "nan.pt"
    torch.save({**src, "actor": {k: v * float("nan") for k, v in src["actor"].items()}}, nan)
    runs = [_argv("sources", bad["passwd.txt"], tmp_path / "runs"),
            _argv("sources", nan, tmp_path / "runs"),
            _argv("evaluate", bad["evil_torch.pt"], tmp_path),
            _argv("resume", truncated, tmp_path)]
    procs = [subprocess.Popen([sys.executable, str(ROOT / "launch.py"), *argv], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for argv in runs]
    for argv, p in zip(runs, procs):
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2, (argv, out, err)
        assert len(err.strip().splitlines()) == 1 and err.startswith("error: "), (argv, err)
        assert "Traceback" not in out + err
    assert not marker.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a mode-000 file all the same; the "
                    "next test injects the PermissionError instead")
def test_a_file_without_read_permission_is_one_line(tmp_path, capsys):
    path = tmp_path / "locked.pt"
    path.write_bytes(SOURCE.read_bytes())
    path.chmod(0)
    assert launch.main(_argv("evaluate", path, tmp_path)) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Permission denied" in err, err


def test_a_read_that_the_os_refuses_is_one_line(tmp_path, monkeypatch, capsys):
    """EACCES (and EIO, a failing disk) from the read itself, injected where torch opens it."""
    import a3c_ptf.checkpoint as checkpoint

    for code in (errno.EACCES, errno.EIO):
        def refuse(path, *args, **kwargs):
            raise OSError(code, os.strerror(code), str(path))

        monkeypatch.setattr(checkpoint.torch, "load", refuse)
        for entry in ("sources", "evaluate"):
            assert launch.main(_argv(entry, SOURCE, tmp_path / "runs")) == 2
            err = capsys.readouterr().err
            assert len(err.strip().splitlines()) == 1 and os.strerror(code) in err, err
