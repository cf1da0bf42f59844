"""Where a figure's runs live on disk, and reading them back (completed runs only).

Layout: ``<out>/<figure>/<method slug>/seed<k>/`` holds the run (``progress.csv``, checkpoint,
TensorBoard events, ``stdout.log``), ``spec.json`` (what was asked) and, once the run reached
its budget, ``done.json`` (its summary). ``<out>/<figure>/`` holds ``sweeps.json`` (one record
per ``run`` command, with its wall time), ``combined.csv`` and ``summary.csv``.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import json
import os
from pathlib import Path

from experiments.figures import Figure, slug
from experiments.stats import curve, read_progress

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "experiments" / "results"
IMAGE_DIR = ROOT / "docs" / "images" / "results"
COMBINED_FIELDS = ("method", "seed", "env_steps", "wall_s", "episodes", "discounted_return",
                   "episodic_return", "success_rate", "sps", "option_switch_frequency")


def figure_dir(out: Path, figure: Figure | str) -> Path:
    return Path(out) / (figure if isinstance(figure, str) else figure.name)


def run_dir(out: Path, figure: Figure | str, method: str, seed: int) -> Path:
    return figure_dir(out, figure) / slug(method) / f"seed{seed}"


def seed_dirs(method_dir: Path) -> list[Path]:
    """The ``seed<k>`` folders of a method (not the ``seed<k>.stale-*`` ones set aside)."""
    if not Path(method_dir).is_dir():
        return []
    return sorted(d for d in Path(method_dir).iterdir()
                  if d.is_dir() and d.name.startswith("seed") and d.name[4:].isdigit())


def read_json(path: Path):
    """A JSON file's content, or None if it is missing or unreadable (e.g. half written)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def write_json(path: Path, obj) -> None:
    """Write through a temp file + rename, so a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)


def sweeps(out: Path, figure: Figure) -> list[dict]:
    return read_json(figure_dir(out, figure) / "sweeps.json") or []


def effective_budget(figure: Figure, out: Path, requested: int | None = None) -> int:
    """The budget to analyse: the one asked for, else the last sweep's, else the default."""
    if requested:
        return int(requested)
    recorded = sweeps(out, figure)
    return int(recorded[-1]["budget"]) if recorded else figure.budget


@functools.lru_cache(maxsize=256)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def source_digests(paths: list[str]) -> dict[str, str]:
    """{path as given: sha256 prefix of the file, or "missing"} (relative to the repository)."""
    out = {}
    for p in paths:
        full = Path(p) if Path(p).is_absolute() else ROOT / p
        try:
            st = full.stat()
            out[p] = _digest(str(full), st.st_mtime_ns, st.st_size)
        except OSError:
            out[p] = "missing"
    return out


def made_with_current_sources(done: dict) -> bool:
    """Whether a run's source files (digests in its key) are still the shipped ones."""
    used = done.get("key", {}).get("sources")
    return not used or source_digests(list(used)) == used


def _finished(figure: Figure, out: Path, budget: int):
    """(method, done.json) of every run of the figure that reached ``budget`` steps."""
    for method in figure.methods:
        for d in seed_dirs(figure_dir(out, figure) / slug(method)):
            done = read_json(d / "done.json")
            if done and done.get("budget", 0) >= budget and done.get("env_steps", 0) >= budget:
                yield method, done


def runs_with_old_sources(figure: Figure, out: Path, budget: int) -> dict[str, int]:
    """method → how many of its runs at ``budget`` were made with sources retrained since."""
    found: dict[str, int] = {}
    for method, done in _finished(figure, out, budget):
        if not made_with_current_sources(done):
            found[method] = found.get(method, 0) + 1
    return found


def completed(figure: Figure, out: Path, budget: int) -> dict[str, dict[int, dict]]:
    """method → {seed: done.json} for the runs that reached at least ``budget`` steps, made with
    the source files as they are now (a run made with sources retrained since is left out: its
    curve belongs to other sources; ``python -m experiments run`` sets it aside and reruns it)."""
    found: dict[str, dict[int, dict]] = {m: {} for m in figure.methods}
    for method, done in _finished(figure, out, budget):
        if made_with_current_sources(done):
            found[method][int(done["seed"])] = done
    return {m: dict(sorted(by_seed.items())) for m, by_seed in found.items()}


def load_progress(figure: Figure, out: Path, budget: int):
    """method → {seed: cleaned progress columns} of the completed runs."""
    return {m: {s: read_progress(run_dir(out, figure, m, s) / "progress.csv") for s in seeds}
            for m, seeds in completed(figure, out, budget).items()}


def load_curves(figure: Figure, out: Path, budget: int, metric: str | None = None):
    """method → {seed: (env steps, values)} of ``metric`` (default: the figure's)."""
    metric = metric or figure.metric
    return {m: {s: curve(p, metric) for s, p in by_seed.items()}
            for m, by_seed in load_progress(figure, out, budget).items()}


def write_combined_csv(figure: Figure, out: Path, budget: int) -> Path:
    """Every completed run's progress rows in one long CSV (``method, seed, ...``)."""
    path = figure_dir(out, figure) / "combined.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COMBINED_FIELDS)
        for method, by_seed in load_progress(figure, out, budget).items():
            for seed, p in by_seed.items():
                for i in range(len(p.get("env_steps", []))):
                    w.writerow([method, seed] + [_cell(p.get(k), i) for k in COMBINED_FIELDS[2:]])
    return path


def _cell(column, i) -> str:
    if column is None or column[i] != column[i]:  # missing column or NaN
        return ""
    v = float(column[i])
    return str(int(v)) if v.is_integer() else f"{v:.6g}"
