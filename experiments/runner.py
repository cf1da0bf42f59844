"""Run a figure's (method, seed) grid as ``launch.py`` subprocesses, in parallel, resumably.

Cores are never oversubscribed: a run needs ``workers + 1`` processes when it has an option
learner (``workers`` otherwise), and runs start only while the processes of all running runs fit
in the cores (a run larger than the machine runs alone). Each run writes into
``<out>/<figure>/<method>/seed<k>/``; a folder with ``done.json`` is complete and skipped; a
folder with a checkpoint but no ``done.json`` (an interrupted run) is resumed with ``--resume``;
a completed run of another figure with the same task, settings and seed is reused (copied).
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable

from experiments.data import (ROOT, figure_dir, read_json, run_dir, seed_dirs,
                              source_digests, write_combined_csv, write_json)
from experiments.figures import Figure
from experiments.stats import GRID_POINTS, curve, final_value, read_progress

OPTION_ALGOS = ("ptf-a3c", "ptf-ppo", "caps")
#: Progress rows each run writes (``--log-every-steps`` at budget / this): the curves' resolution
#: is then the same for every method, fast or slow, and is the statistics' grid, on which the
#: steps to threshold are read.
ROWS_PER_RUN = GRID_POINTS


def available_cores() -> int:
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


@dataclass(frozen=True)
class RunSpec:
    """One (method, seed) run of a figure."""

    figure: str
    method: str
    seed: int
    task: str
    overrides: dict = field(hash=False)
    budget: int
    workers: int
    run_dir: Path
    log_every: float = 2.0
    checkpoint_every: float = 60.0

    @property
    def label(self) -> str:
        return f"{self.figure} {self.method} seed {self.seed}"

    @property
    def log_every_steps(self) -> int:
        """A progress row every 1/``ROWS_PER_RUN`` of the budget, whatever the run's speed."""
        return max(1, self.budget // ROWS_PER_RUN)

    @property
    def uses_options(self) -> bool:
        return self.overrides.get("algo", "ptf-a3c") in OPTION_ALGOS

    @property
    def processes(self) -> int:
        """CPU-bound processes of the run: its workers and, with options, the learner."""
        return self.workers + (1 if self.uses_options else 0)

    @property
    def budget_scheduled(self) -> bool:
        """Whether the budget sets one of the run's schedules (f or ε on the budget clock): then
        a longer run is another experiment, not a longer one, and covers no shorter run."""
        from a3c_ptf.presets import preset_values
        o = self.overrides
        algo = o.get("algo", "ptf-a3c")
        resolved = {**preset_values(o.get("preset", "default"), self.task.split("-")[0], algo), **o}
        return any(resolved.get(k) == "budget" for k in ("transfer_clock", "epsilon_clock"))

    def covered_by(self, done: dict) -> bool:
        """Whether a completed run (its ``done.json``) of this run's key covers this run's budget."""
        if done.get("env_steps", 0) < self.budget:
            return False
        return not self.budget_scheduled or done.get("budget") == self.budget

    @property
    def key(self) -> dict:
        """What makes two runs the same experiment (the budget may differ: longer covers shorter).

        With options it includes a digest of each source file, so results made with sources
        that were retrained since are not taken for current ones.
        """
        key = {"task": self.task, "seed": self.seed, "workers": self.workers,
               "overrides": {k: self.overrides[k] for k in sorted(self.overrides)}}
        if self.uses_options:
            key["sources"] = source_digests(self.overrides.get("sources")
                                            or default_sources(self.task))
        return key

    def fresh_command(self) -> list[str]:
        cmd = [sys.executable, str(ROOT / "launch.py"), "--task", self.task,
               "--workers", str(self.workers), "--total-steps", str(self.budget),
               "--seed", str(self.seed), "--logdir", str(self.run_dir.parent),
               "--run-name", self.run_dir.name, "--log-every", str(self.log_every),
               "--checkpoint-every", str(self.checkpoint_every),
               "--log-every-steps", str(self.log_every_steps)]
        return cmd + override_flags({"preset": "paper", **self.overrides}) + NO_EPISODE_BUDGET

    def resume_command(self) -> list[str]:
        return [sys.executable, str(ROOT / "launch.py"), "--resume", str(self.run_dir),
                "--total-steps", str(self.budget), "--log-every-steps", str(self.log_every_steps),
                *NO_EPISODE_BUDGET]


#: A method is a set of changes to the paper's configuration, ``--preset paper`` unless it names
#: another preset (experiments/figures.py): the stored runs were made while the paper's was
#: launch.py's default, and their keys (the overrides alone) still name the same experiment.
#:
#: A figure's budget is in env steps, its x-axis: a preset's budget in episodes (the authors'
#: reacher stops at 10,000, ≈ 800k steps once solved) must not end a run before it.
NO_EPISODE_BUDGET = ["--total-episodes", "0"]


def default_sources(task: str) -> list[str]:
    """The shipped source files a task's domain uses when no --sources is given."""
    from envs.tasks import SOURCE_TASKS, get_task

    return [f"sources/{name}.pt" for name in SOURCE_TASKS[get_task(task).domain]]


def override_flags(overrides: dict) -> list[str]:
    """Config overrides as launch.py flags (``{"double_max": True}`` → ``--double-max true``)."""
    out = []
    for k, v in overrides.items():
        if k == "workers":
            continue  # RunSpec.workers carries it
        out.append("--" + k.replace("_", "-"))
        if isinstance(v, bool):
            out.append("true" if v else "false")
        elif isinstance(v, (list, tuple)):
            out.extend(str(x) for x in v)
        else:
            out.append(str(v))
    return out


def plan(figure: Figure, out: Path, seeds: int | None = None, budget: int | None = None,
         workers: int | None = None, log_every: float = 2.0,
         checkpoint_every: float = 60.0, first_seed: int = 1) -> list[RunSpec]:
    """Every run of the figure at seeds first_seed..seeds, seed-major (so a partial sweep has
    every method at each seed)."""
    seeds = seeds or figure.seeds
    budget = budget or figure.budget
    if first_seed > seeds:
        raise ValueError(f"--first-seed {first_seed} is above the last seed, {seeds}: "
                         f"give a first seed from 1 to {seeds}")
    specs = []
    for seed in range(first_seed, seeds + 1):
        for method, overrides in figure.methods.items():
            w = int(overrides.get("workers", workers or figure.workers))
            specs.append(RunSpec(figure.name, method, seed, figure.task, dict(overrides),
                                 int(budget), w, run_dir(out, figure, method, seed),
                                 log_every, checkpoint_every))
    return specs


# --- deciding what a run needs --------------------------------------------------------------
def done_index(out: Path) -> list[tuple[Path, dict]]:
    """Every completed run under ``out`` (for reuse across figures)."""
    found = []
    for method_dir in Path(out).glob("*/*/"):
        for d in seed_dirs(method_dir):
            done = read_json(d / "done.json")
            if done and "reused_from" not in done:
                found.append((d, done))
    return found


def decide(spec: RunSpec, index: list[tuple[Path, dict]], restart: bool = False):
    """(action, detail): skip | reuse (from) | resume | fresh, and whether the folder is stale."""
    d = spec.run_dir
    done = read_json(d / "done.json")
    asked = read_json(d / "spec.json")
    stale = (done is not None and done.get("key") != spec.key) or \
            (asked is not None and asked.get("key") != spec.key)
    if not stale and done is not None and spec.covered_by(done):
        return "skip", None, False
    for other, other_done in index:
        if other != d and other_done.get("key") == spec.key and spec.covered_by(other_done):
            return "reuse", other, stale
    if not stale and not restart and (d / "checkpoint.pt").exists():
        return "resume", None, False
    return "fresh", None, stale


def set_aside(d: Path) -> Path:
    """Keep a folder whose settings no longer match the figure, under a new name."""
    stamp = f"{d.name}.stale-{datetime.now():%Y%m%d-%H%M%S}"
    target, n = d.with_name(stamp), 1
    while target.exists():
        target, n = d.with_name(f"{stamp}-{n}"), n + 1
    d.rename(target)
    return target


# --- doing one run --------------------------------------------------------------------------
@dataclass
class Outcome:
    spec: RunSpec
    status: str  # ok | skipped | reused | failed | interrupted
    wall_s: float = 0.0
    detail: str = ""
    final: float = math.nan


def launch_subprocess(spec: RunSpec, command: list[str], register: Callable) -> int:
    """Run launch.py in its own session (so a terminal Ctrl-C reaches only the runner)."""
    with open(spec.run_dir / "stdout.log", "a") as log:
        log.write(f"\n$ {' '.join(command)}\n")
        log.flush()
        proc = subprocess.Popen(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        register(proc)
        return proc.wait()


def finalize(spec: RunSpec, wall_s: float, attempts: int) -> dict | None:
    """Write ``done.json`` if the run's progress reached its budget; return it (else None)."""
    path = spec.run_dir / "progress.csv"
    progress = read_progress(path) if path.exists() else {}
    steps = progress.get("env_steps")
    if steps is None or len(steps) == 0 or steps[-1] < spec.budget:
        return None
    x, y = curve(progress)
    counters = {}
    if (spec.run_dir / "checkpoint.pt").exists():
        from a3c_ptf.checkpoint import LoadError, load_checkpoint
        try:
            counters = {k: int(v) for k, v in load_checkpoint(spec.run_dir)[0]["counters"].items()}
        except (LoadError, KeyError):
            counters = {}
    done = {"figure": spec.figure, "method": spec.method, "seed": spec.seed,
            "task": spec.task, "overrides": spec.overrides, "workers": spec.workers,
            "budget": spec.budget, "key": spec.key, "env_steps": int(steps[-1]),
            "wall_s": round(float(progress["wall_s"][-1]), 2),
            "final_discounted_return": final_value(x, y, spec.budget),
            "counters": counters, "attempts": attempts, "runner_wall_s": round(wall_s, 2),
            "finished": datetime.now().isoformat(timespec="seconds")}
    write_json(spec.run_dir / "done.json", done)
    return done


def reuse(spec: RunSpec, source: Path) -> dict:
    """Copy another figure's identical completed run (its progress and summary)."""
    if spec.run_dir.exists():
        shutil.rmtree(spec.run_dir)  # an unfinished copy of the same experiment
    spec.run_dir.mkdir(parents=True)
    shutil.copy2(source / "progress.csv", spec.run_dir / "progress.csv")
    done = read_json(source / "done.json")
    done.update(figure=spec.figure, method=spec.method, reused_from=str(source))
    write_json(spec.run_dir / "done.json", done)
    return done


def perform(spec: RunSpec, action: str, source: Path | None, register: Callable,
            launcher: Callable = launch_subprocess) -> Outcome:
    """Do one run's action and report how it went."""
    t0 = time.monotonic()
    if action == "reuse":
        done = reuse(spec, source)
        return Outcome(spec, "reused", 0.0, f"from {source}", done["final_discounted_return"])
    if action == "fresh" and spec.run_dir.exists():
        shutil.rmtree(spec.run_dir)  # never append to the progress of a run that left no checkpoint
    spec.run_dir.mkdir(parents=True, exist_ok=True)
    asked = read_json(spec.run_dir / "spec.json") or {"attempts": 0}
    asked.update(key=spec.key, budget=spec.budget, attempts=asked["attempts"] + 1)
    write_json(spec.run_dir / "spec.json", asked)
    command = spec.resume_command() if action == "resume" else spec.fresh_command()
    rc = launcher(spec, command, register)
    wall = time.monotonic() - t0
    if rc == 0:
        done = finalize(spec, wall, asked["attempts"])
        if done is not None:
            return Outcome(spec, "ok", wall, action, done["final_discounted_return"])
        return Outcome(spec, "failed", wall, "exited 0 before its budget (see stdout.log)")
    if rc in (130, 143, -signal.SIGINT, -signal.SIGTERM):
        return Outcome(spec, "interrupted", wall, f"exit {rc}; resumes next time")
    tail = _tail(spec.run_dir / "stdout.log")
    return Outcome(spec, "failed", wall, f"exit {rc}: {tail}")


def _tail(path: Path) -> str:
    try:
        lines = [l for l in path.read_text().splitlines() if l.strip()]
    except OSError:
        return ""
    return lines[-1][:200] if lines else ""


# --- many runs at once ----------------------------------------------------------------------
def default_jobs(specs: list[RunSpec], cores: int) -> int:
    """As many runs as the smallest run fits into the cores, at least one."""
    if not specs:
        return 1
    return max(1, cores // min(s.processes for s in specs))


def fits(spec: RunSpec, running: list[RunSpec], cores: int, jobs: int) -> bool:
    """May ``spec`` start now? Its processes plus the running ones fit the cores (or it runs alone)."""
    if len(running) >= jobs:
        return False
    if not running:
        return True
    return sum(r.processes for r in running) + spec.processes <= cores


def execute(work: list[tuple[RunSpec, str, Path | None]], cores: int, jobs: int,
            log: Callable = print, launcher: Callable = launch_subprocess) -> list[Outcome]:
    """Run the work items in parallel within the cores; Ctrl-C stops them with a checkpoint."""
    pending = list(work)
    running: dict = {}  # future -> spec
    outcomes: list[Outcome] = []
    procs: dict[Path, subprocess.Popen] = {}
    lock = threading.Lock()
    stopping = False
    t0 = time.monotonic()
    total = len(work)
    to_run = sum(action != "reuse" for _, action, _ in work)  # reused copies take no time

    def register(spec):
        def _reg(proc):
            with lock:
                procs[spec.run_dir] = proc
                if stopping:  # started just as the sweep was being stopped
                    _signal(proc, signal.SIGINT)
        return _reg

    def stop_all(sig):
        with lock:
            for proc in procs.values():
                _signal(proc, sig)

    old = _install_sigterm()
    try:
        with ThreadPoolExecutor(max_workers=max(jobs, 1)) as pool:
            while pending or running:
                try:
                    while not stopping:
                        nxt = next((w for w in pending if fits(w[0], list(running.values()),
                                                             cores, jobs)), None)
                        if nxt is None:
                            break
                        pending.remove(nxt)
                        spec, action, source = nxt
                        running[pool.submit(perform, spec, action, source, register(spec),
                                            launcher)] = spec
                    if not running:
                        break
                    finished, _ = wait(list(running), timeout=1.0, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        spec = running.pop(fut)
                        try:
                            outcome = fut.result()
                        except Exception as e:  # a bug or a disk problem: report, go on
                            outcome = Outcome(spec, "failed", 0.0, f"{type(e).__name__}: {e}")
                        with lock:
                            procs.pop(spec.run_dir, None)
                        if stopping and outcome.status == "failed":  # e.g. hit while starting
                            outcome.status = "interrupted"
                        outcomes.append(outcome)
                        ran = sum(o.status != "reused" for o in outcomes)
                        elapsed = time.monotonic() - t0
                        eta = elapsed / ran * (to_run - ran) if ran else math.nan
                        log(progress_line(outcome, len(outcomes), total, elapsed, eta))
                except KeyboardInterrupt:
                    if stopping:  # a second Ctrl-C: the supervisors stop waiting too
                        stop_all(signal.SIGTERM)
                        continue
                    stopping = True
                    log(f"stopping: {len(running)} running run(s) write a checkpoint and stop; "
                        f"run the same command again to resume")
                    stop_all(signal.SIGINT)
                    pending.clear()
    finally:
        _restore_sigterm(old)
    return outcomes


def _signal(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            pass


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _install_sigterm():
    if threading.current_thread() is threading.main_thread():
        return signal.signal(signal.SIGTERM, _raise_interrupt)
    return None


def _restore_sigterm(old) -> None:
    if old is not None:
        signal.signal(signal.SIGTERM, old)


def fmt_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    h, m = divmod(s // 60, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s % 60:02d}s"


def progress_line(o: Outcome, k: int, n: int, elapsed: float, eta: float) -> str:
    """``[k/n] fig4 PTF-A3C seed 3: ok in 4m05s (final 3.912) | elapsed …, ETA …``.

    The ETA assumes the remaining runs go at the pace of those finished so far.
    """
    what = f"{o.status} in {fmt_duration(o.wall_s)}" if o.status != "reused" else "reused"
    if math.isfinite(o.final):
        what += f" (final return {o.final:.3f})"
    if o.status in ("failed", "interrupted"):
        what += f": {o.detail}"
    return f"[{k}/{n}] {o.spec.label}: {what} | elapsed {fmt_duration(elapsed)}, " \
           f"ETA {fmt_duration(eta)}"


# --- a figure ------------------------------------------------------------------------------
@dataclass
class SweepReport:
    figure: str
    planned: int
    skipped: int
    outcomes: list[Outcome]
    wall_s: float
    record: dict

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def ok(self) -> bool:
        return self.count("failed") == 0 and self.count("interrupted") == 0


def run_figure(figure: Figure, out: Path, seeds: int | None = None, budget: int | None = None,
               workers: int | None = None, jobs: int | None = None, cores: int | None = None,
               log_every: float = 2.0, checkpoint_every: float = 60.0, restart: bool = False,
               dry_run: bool = False, log: Callable = print, command: str | None = None,
               launcher: Callable = launch_subprocess, first_seed: int = 1,
               whole: Figure | None = None) -> SweepReport:
    """Plan, skip what is done, run the rest, record the sweep and write the combined CSV.

    ``whole``: the figure ``figure`` was restricted from (``--methods``), so that combined.csv
    keeps every method's completed runs, not only the methods of this sweep."""
    out = Path(out)
    cores = available_cores() if cores is None else min(cores, available_cores())
    specs = plan(figure, out, seeds, budget, workers, log_every, checkpoint_every, first_seed)
    index = done_index(out)
    work, skipped = [], 0
    for spec in specs:
        action, source, stale = decide(spec, index, restart)
        if action == "skip":
            skipped += 1
            continue
        if stale and spec.run_dir.exists():
            if dry_run:  # a dry run changes nothing on disk
                log(f"{spec.label}: its folder was made with other settings; a run would set "
                    f"it aside")
            else:
                log(f"{spec.label}: its folder was made with other settings; kept as "
                    f"{set_aside(spec.run_dir).name}")
        work.append((spec, action, source))
    to_run = [w[0] for w in work if w[1] != "reuse"]
    jobs = jobs or default_jobs(to_run, cores)
    big = sorted({s.processes for s in to_run if s.processes > cores})
    log(f"{figure.name} ({figure.task}): {len(specs)} runs ({len(specs) // len(figure.methods)} "
        f"seeds{f' from seed {first_seed}' if first_seed > 1 else ''} × "
        f"{len(figure.methods)} methods), budget {specs[0].budget:,} env steps, "
        f"{'/'.join(map(str, sorted({s.workers for s in specs})))} worker(s) per run; "
        f"{skipped} complete, "
        f"{sum(w[1] == 'reuse' for w in work)} reused, "
        f"{sum(w[1] == 'resume' for w in work)} to resume, "
        f"{sum(w[1] == 'fresh' for w in work)} to start; {cores} cores, at most {jobs} at once")
    if big:
        log(f"note: runs of {big} processes exceed the {cores} cores: they run one at a time")
    if dry_run:
        for spec, action, source in work:
            log(f"  {action:6s} {spec.label} ({spec.processes} processes)"
                + (f" from {source}" if source else ""))
        return SweepReport(figure.name, len(specs), skipped, [], 0.0, {})
    started = datetime.now()
    t0 = time.monotonic()
    outcomes = execute(work, cores, jobs, log, launcher) if work else []
    wall = time.monotonic() - t0
    record = {"started": started.isoformat(timespec="seconds"),
              "finished": datetime.now().isoformat(timespec="seconds"),
              "wall_s": round(wall, 1), "budget": specs[0].budget,
              "seeds": len(specs) // len(figure.methods), "first_seed": first_seed,
              "workers": specs[0].workers,
              "jobs": jobs, "cores": cores, "planned": len(specs), "skipped": skipped,
              "command": command}
    for status in ("ok", "reused", "failed", "interrupted"):
        record[status] = sum(o.status == status for o in outcomes)
    if work:
        history = read_json(figure_dir(out, figure) / "sweeps.json") or []
        figure_dir(out, figure).mkdir(parents=True, exist_ok=True)
        write_json(figure_dir(out, figure) / "sweeps.json", history + [record])
    write_combined_csv(whole or figure, out, specs[0].budget)
    report = SweepReport(figure.name, len(specs), skipped, outcomes, wall, record)
    log(f"{figure.name}: {record['ok']} ran, {record['reused']} reused, {skipped} were complete, "
        f"{record['failed']} failed, {record['interrupted']} interrupted; "
        f"wall {fmt_duration(wall)}")
    return report

