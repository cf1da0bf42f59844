"""experiments/: statistics on hand-computed numbers, the runner's scheduling, skip, resume and
reuse logic with a fake launcher, plots and report from synthetic runs, one tiny real sweep."""
import csv
import dataclasses
import json
import math
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import launch

from a3c_ptf.config import Config
from experiments import data, report, runner, scaling, stats
from experiments.__main__ import main as cli
from experiments.data import completed, read_json, run_dir
from experiments.figures import FIGURES, Figure, default_method, slug
from experiments.plots import plot_figure
from experiments.report import PENDING, regenerate_command, write_report
from envs.tasks import TASKS

ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("env_steps", "wall_s", "episodes", "discounted_return", "episodic_return",
          "episodic_length", "success_rate", "sps", "option_switch_frequency")


# --- statistics ---------------------------------------------------------------------------
def test_steps_to_threshold_interpolates_between_points():
    x, y = [0, 10, 20, 30], [0.0, 1.0, 2.0, 3.0]
    assert stats.steps_to_threshold(x, y, 1.5) == pytest.approx(15.0)
    assert stats.steps_to_threshold(x, y, 3.0) == pytest.approx(30.0)
    assert stats.steps_to_threshold(x, y, 3.5) is None
    assert stats.steps_to_threshold(x, [2.0, 0, 0, 0], 1.0) == 0.0
    # The first crossing counts, even if the curve falls back later.
    assert stats.steps_to_threshold(x, [0.0, 4.0, 0.0, 4.0], 2.0) == pytest.approx(5.0)


def test_a_noisy_first_row_above_the_value_does_not_count_as_reaching_it():
    """A run's first progress row averages its first few episodes: one lucky row at the start
    must not count as reaching a value that the curve reaches only later."""
    grid = stats.step_grid(1000, 100)
    rising = np.clip(grid / 1000 - 0.2, 0, None)  # reaches 0.5 at 700
    lucky = rising.copy()
    lucky[0] = 0.9  # 17 episodes' mean in the first row
    runs = {"m": {1: (grid, rising), 2: (grid, lucky)}}
    summary = stats.summarize(runs, 1000, optimum=0.5 / 0.9)[0]["m"]
    assert summary.steps[0] == pytest.approx(summary.steps[1], abs=1)
    assert 650 < summary.steps[1] < 750
    # The scaling study and the benchmarks read a single curve the same way.
    assert stats.first_step_at(grid, lucky, 0.5) == pytest.approx(summary.steps[1])


def test_auc_of_a_linear_curve_and_final_and_initial_values():
    x = np.linspace(0, 100, 11)
    assert stats.auc(x, x / 100, 100) == pytest.approx(0.5)
    assert stats.auc(x, np.full(11, 3.0), 100) == pytest.approx(3.0)
    assert stats.final_value(x, x, 100) == pytest.approx(95.0)  # mean of 90 and 100
    assert stats.initial_value(x, x, 100) == pytest.approx(5.0)  # mean of 0 and 10


def test_iqm_of_known_lists():
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert stats.iqm([5, 1, 3, 2]) == pytest.approx(2.5)  # mean of 2, 3
    assert stats.iqm([2.0] * 7) == pytest.approx(2.0)


def test_resample_interpolates_and_holds_the_ends():
    out = stats.resample([10, 20], [1.0, 3.0], [0, 10, 15, 20, 30])
    assert out.tolist() == pytest.approx([1.0, 1.0, 2.0, 3.0, 3.0])
    assert np.isnan(stats.resample([], [], [0, 1])).all()
    assert stats.step_grid(100, 4).tolist() == [0, 25, 50, 75, 100]


def test_smooth_keeps_lines_and_spreads_a_spike():
    line = np.arange(10.0)
    assert stats.smooth(line, 5) == pytest.approx(line)
    assert stats.smooth([0, 0, 3, 0, 0], 3).tolist() == pytest.approx([0, 1, 1, 1, 0])


def test_threshold_is_a_fraction_of_the_target_from_zero_or_below():
    assert stats.threshold(4.25) == pytest.approx(3.825)
    assert stats.threshold(1.0, initial=0.2) == pytest.approx(0.9)
    assert stats.threshold(1.0, initial=-0.05) == pytest.approx(-0.05 + 0.9 * 1.05)


def test_bootstrap_is_seeded_and_handles_small_samples():
    v = [1.0, 2.0, 3.0, 4.0, 10.0]
    a, b = stats.bootstrap_ci(v), stats.bootstrap_ci(v)
    assert a[0] == pytest.approx(4.0) and (a[1], a[2]) == (b[1], b[2])
    assert a[1] < 4.0 < a[2] and 1.0 <= a[1] and a[2] <= 10.0
    one = stats.bootstrap_ci([3.0])
    assert one[0] == 3.0 and math.isnan(one[1]) and math.isnan(one[2])
    same = stats.bootstrap_ci([2.0, 2.0, 2.0])
    assert float(same[1]) == float(same[2]) == 2.0
    band = stats.bootstrap_ci(np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 8.0]]))
    assert band[0].tolist() == pytest.approx([2.0, 4.0]) and band[1].shape == (2,)


def _write_progress(path: Path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FIELDS)
        for r in rows:
            w.writerow([r.get(k, "") for k in FIELDS])


def test_read_progress_drops_stale_rows_and_continues_the_clock_after_a_resume(tmp_path):
    rows = [{"env_steps": 0, "wall_s": 0.5}, {"env_steps": 100, "wall_s": 1.0,
                                              "discounted_return": 1.0},
            {"env_steps": 200, "wall_s": 1.5, "discounted_return": 9.0},  # after the checkpoint
            {"env_steps": 150, "wall_s": 0.2, "discounted_return": 2.0},  # resumed at 150
            {"env_steps": 250, "wall_s": 0.7, "discounted_return": 3.0}]
    _write_progress(tmp_path / "p.csv", rows)
    p = stats.read_progress(tmp_path / "p.csv")
    assert p["env_steps"].tolist() == [0, 100, 150, 250]
    assert p["wall_s"].tolist() == pytest.approx([0.5, 1.0, 1.7, 2.2])
    x, y = stats.curve(p)
    assert x.tolist() == [100, 150, 250] and y.tolist() == [1.0, 2.0, 3.0]


def test_sps_after_warmup_and_wall_at_step():
    # 7 s of start-up at 0 steps, 100 steps/s, then a last row written at shutdown.
    steps = [0.0, 0.0] + list(range(100, 1100, 100)) + [1000.0]
    wall = [0.0, 7.0] + [7.0 + k for k in range(1, 11)] + [20.0]
    p = {"env_steps": np.array(steps, float), "wall_s": np.array(wall)}
    assert stats.sps_after_warmup(p) == pytest.approx(100.0)
    assert stats.wall_at_step(p, 550) == pytest.approx(12.5)
    assert math.isnan(stats.wall_at_step(p, 5000))


def test_the_grid_is_the_runners_row_resolution_and_summaries_state_the_rows_spacing():
    assert stats.GRID_POINTS == runner.ROWS_PER_RUN
    x = np.arange(0, 100_001, 500.0)
    assert stats.row_spacing(x) == 500.0
    out, _ = stats.summarize({"m": {1: (x, np.where(x >= 41_250, 4.0, 0.0))}}, 100_000,
                             optimum=4.0, window=1)
    assert out["m"].resolution == 500.0 and 41_000 < out["m"].steps[0] <= 41_500


def test_summarize_counts_unreached_seeds_at_the_budget():
    grid = np.linspace(0, 1000, 11)
    runs = {"fast": {1: (grid, grid / 250), 2: (grid, grid / 250)},  # reaches 3.6 at 900
            "slow": {1: (grid, grid / 500), 2: (grid, np.zeros(11))}}  # 2 at the end: never
    out, thr = stats.summarize(runs, 1000, optimum=4.0, window=1, points=10)
    assert thr == pytest.approx(3.6)
    assert out["fast"].steps == pytest.approx([900.0, 900.0]) and out["fast"].reached == 2
    assert out["slow"].steps == [None, None] and out["slow"].steps_est.value == 1000
    assert out["fast"].auc.value == pytest.approx(2.0)  # mean of 4x/1000 over [0, 1000]
    # Without an optimum the target is the best mean final return (fast: mean of 3.6 and 4).
    out, thr = stats.summarize(runs, 1000, window=1, points=10)
    assert thr == pytest.approx(0.9 * 3.8)


# --- figure definitions -------------------------------------------------------------------
def test_every_figure_is_runnable_as_defined(monkeypatch):
    monkeypatch.chdir(ROOT)  # the sources of fig6 are named relative to the repository
    for fig in FIGURES.values():
        assert fig.task in TASKS, fig.name
        assert fig.methods and fig.budget > 0 and fig.seeds > 0
        for method, overrides in fig.methods.items():
            Config(**{**overrides, "task": fig.task}).validate()
            for src in overrides.get("sources", []):
                assert (ROOT / src).exists(), src
        slugs = [slug(m) for m in fig.methods]
        assert len(set(slugs)) == len(slugs), fig.name
    assert FIGURES["fig4"].optimum == 4.25 and FIGURES["fig5"].optimum == 4.26
    assert slug("PTF-A3C λ=0.01") == "ptf-a3c-lambda-0.01"


def test_commands_parse_with_launch_py_into_the_intended_config(tmp_path):
    import launch

    fig = FIGURES["sensitivity"]
    spec = next(s for s in runner.plan(fig, tmp_path, seeds=2, budget=5000)
                if s.method == "PTF-A3C double max" and s.seed == 2)
    args = launch.build_parser().parse_args(spec.fresh_command()[2:])
    c = launch.config_from_args(args)
    assert (c.algo, c.task, c.double_max, c.seed, c.total_steps, c.workers) == \
        ("ptf-a3c", "grid-gprime", True, 2, 5000, 1)
    assert Path(c.logdir) / c.run_name == run_dir(tmp_path, fig, spec.method, 2)
    # Rows by env steps, at least 100 per run, for fresh and resumed runs alike.
    assert c.log_every_steps == 5000 // runner.ROWS_PER_RUN and 5000 // c.log_every_steps >= 100
    resumed = launch.build_parser().parse_args(spec.resume_command()[2:])
    assert launch.config_from_args(resumed).log_every_steps == c.log_every_steps
    six = next(s for s in runner.plan(FIGURES["fig6"], tmp_path) if s.method == "Deep-CAPS")
    c = launch.config_from_args(launch.build_parser().parse_args(six.fresh_command()[2:]))
    assert c.algo == "caps" and len(c.sources) == 4 and "imperfect" in c.sources[0]
    assert runner.override_flags({"xi": "adaptive", "imitation_coef": 0.01}) == \
        ["--xi", "adaptive", "--imitation-coef", "0.01"]
    # The budget is in env steps even where a preset sets one in episodes (reacher: 10,000).
    ten = next(s for s in runner.plan(FIGURES["fig10"], tmp_path)
               if s.method == "PTF-A3C authors preset")
    c = launch.config_from_args(launch.build_parser().parse_args(ten.fresh_command()[2:]))
    assert c.preset == "authors" and c.total_episodes == 0 and c.total_steps == ten.budget


# --- the runner, with a fake launcher -------------------------------------------------------
def _tiny(name="t", methods=None, task="grid-g", budget=1000, seeds=2):
    methods = methods or {"A3C": {"algo": "a3c"}, "PTF-A3C": {"algo": "ptf-a3c"}}
    return Figure(name=name, paper="extra", title=name, task=task, methods=methods,
                  panels=(("all", tuple(methods)),), budget=budget, seeds=seeds, optimum=4.25,
                  claims=("PTF-A3C learns faster than A3C",))


class FakeLauncher:
    """Stands in for launch.py: writes a progress.csv, optionally stops early (exit 130)."""

    def __init__(self, interrupt=(), delay=0.0):
        self.calls, self.interrupt, self.delay = [], set(interrupt), delay
        self.lock, self.live, self.peak, self.overlaps = threading.Lock(), [], 0, 0

    def __call__(self, spec, command, register):
        with self.lock:
            self.calls.append((spec.method, spec.seed, command))
            self.live.append(spec)
            if len(self.live) > 1:  # a run larger than the machine runs alone, the rest share
                self.peak = max(self.peak, sum(s.processes for s in self.live))
            self.overlaps = max(self.overlaps, len(self.live))
        time.sleep(self.delay)
        start = 0
        if "--resume" in command:
            start = int(stats.read_progress(spec.run_dir / "progress.csv")["env_steps"][-1])
        stop = spec.budget // 2 if (spec.method, spec.seed) in self.interrupt else spec.budget
        rows = [{"env_steps": s, "wall_s": i * 0.5, "discounted_return": 4.0 * s / spec.budget}
                for i, s in enumerate(range(start, stop + 1, spec.budget // 10))]
        path = spec.run_dir / "progress.csv"
        if path.exists():
            with open(path, "a", newline="") as f:
                w = csv.writer(f)
                for r in rows:
                    w.writerow([r.get(k, "") for k in FIELDS])
        else:
            _write_progress(path, rows)
        with self.lock:
            self.live.remove(spec)
        if (spec.method, spec.seed) in self.interrupt:
            (spec.run_dir / "checkpoint.pt").write_text("not a real checkpoint")
            self.interrupt.discard((spec.method, spec.seed))
            return 130
        return 0


def test_the_figures_default_method_is_what_launch_runs_with_no_flags(tmp_path):
    """"PTF-A3C default" (experiments/figures.py) runs as ``launch.py --algo ptf-a3c`` with no
    other flag; "PTF-A3C" (no preset named) as the paper's. Budgets are the runner's."""
    bookkeeping = {"preset", "total_steps", "total_episodes", "sources", "seed", "workers",
                   "logdir", "run_name", "log_every", "checkpoint_every", "log_every_steps"}

    def settings(c):
        out = {k: v for k, v in vars(c).items() if k not in bookkeeping}
        return out, [Path(s).resolve() for s in c.sources or []]

    for fig, task in (("fig3", "grid-g"), ("fig8", "pinball-g"), ("fig10", "reacher-T")):
        spec = {s.method: s for s in runner.plan(FIGURES[fig], tmp_path, seeds=1)}
        if fig == "fig10":  # on reacher the default is the authors' preset, and its runs
            assert FIGURES[fig].methods["PTF-A3C authors preset"] == default_method("reacher")
            spec["PTF-A3C default"] = spec["PTF-A3C authors preset"]
        parse = lambda argv: launch.config_from_args(launch.build_parser().parse_args(argv))
        ran = parse(spec["PTF-A3C default"].fresh_command()[2:])
        assert settings(ran) == settings(parse(["--algo", "ptf-a3c", "--task", task]))
        paper = parse(spec["PTF-A3C"].fresh_command()[2:])
        assert settings(paper) == settings(parse(["--preset", "paper", "--task", task]))
        assert settings(paper) != settings(ran)
        if fig == "fig8":  # and PTF-PPO's on pinball
            ppo = parse(spec["PTF-PPO default"].fresh_command()[2:])
            assert settings(ppo) == settings(parse(["--algo", "ptf-ppo", "--task", task]))


def test_processes_per_run_and_default_jobs(tmp_path):
    specs = runner.plan(_tiny(), tmp_path, seeds=1)
    assert {s.method: s.processes for s in specs} == {"A3C": 1, "PTF-A3C": 2}
    assert runner.default_jobs([s for s in specs if s.method == "PTF-A3C"], 2) == 1
    assert runner.default_jobs([s for s in specs if s.method == "A3C"], 2) == 2
    wide = runner.plan(_tiny(), tmp_path, seeds=1, workers=3)
    assert [s.processes for s in wide] == [3, 4]
    assert runner.default_jobs(wide, 2) == 1


def test_execute_never_runs_more_processes_than_cores(tmp_path):
    methods = {"A3C": {"algo": "a3c"}, "PTF-A3C": {"algo": "ptf-a3c"},
               "PPO": {"algo": "ppo"}, "big": {"algo": "caps", "workers": 4}}
    fake = FakeLauncher(delay=0.05)
    specs = runner.plan(_tiny(methods=methods), tmp_path, seeds=3)
    outcomes = runner.execute([(s, "fresh", None) for s in specs], cores=4, jobs=4,
                              log=lambda *_: None, launcher=fake)
    assert len(outcomes) == len(specs) and all(o.status == "ok" for o in outcomes)
    assert 0 < fake.peak <= 4  # shared runs never above the cores; the 5-process run alone
    assert fake.overlaps >= 2  # and the small runs did share the machine


def test_first_seed_splits_a_sweep_and_a_first_seed_past_the_last_is_refused(tmp_path, capsys):
    fig = _tiny()
    fake = FakeLauncher()
    r = runner.run_figure(fig, tmp_path, seeds=3, first_seed=3, log=lambda *_: None,
                          launcher=fake)
    assert {(o.spec.method, o.spec.seed) for o in r.outcomes} == \
        {(m, 3) for m in fig.methods}  # seeds 1 and 2 are left to another runner
    assert r.record["first_seed"] == 3
    assert cli(["run", "fig3", "--seeds", "2", "--first-seed", "5", "--dry-run",
                "--out", str(tmp_path)]) == 2
    assert "give a first seed from 1 to 2" in capsys.readouterr().err


def test_a_sweep_of_some_methods_keeps_the_others_in_the_combined_csv(tmp_path, monkeypatch):
    fig = _tiny()
    runner.run_figure(fig, tmp_path, log=lambda *_: None, launcher=FakeLauncher())
    part = dataclasses.replace(fig, methods={"A3C": fig.methods["A3C"]}, panels=())
    runner.run_figure(part, tmp_path, seeds=3, log=lambda *_: None, launcher=FakeLauncher(),
                      whole=fig)
    with open(tmp_path / "t" / "combined.csv") as f:
        rows = {(r["method"], r["seed"]) for r in csv.DictReader(f)}
    assert rows == {("A3C", "1"), ("A3C", "2"), ("A3C", "3"), ("PTF-A3C", "1"), ("PTF-A3C", "2")}
    seen = {}  # and `run --methods` hands the runner the whole figure
    monkeypatch.setattr(runner, "run_figure", lambda f, *a, **k: seen.update(f=f, **k) or
                        runner.SweepReport(f.name, 0, 0, [], 0.0, {}))
    assert cli(["run", "fig3", "--methods", "A3C", "--dry-run", "--out", str(tmp_path)]) == 0
    assert list(seen["f"].methods) == ["A3C"] and len(seen["whole"].methods) > 1


def test_interrupted_runs_resume_and_complete_ones_are_skipped(tmp_path):
    fig = _tiny()
    fake = FakeLauncher(interrupt={("PTF-A3C", 2)})
    lines = []
    r = runner.run_figure(fig, tmp_path, log=lines.append, launcher=fake)
    assert (r.count("ok"), r.count("interrupted")) == (3, 1)
    assert not (run_dir(tmp_path, fig, "PTF-A3C", 2) / "done.json").exists()
    assert any("[4/4]" in line and "ETA" in line for line in lines)

    fake.calls.clear()
    r = runner.run_figure(fig, tmp_path, log=lines.append, launcher=fake)
    assert r.skipped == 3 and r.count("ok") == 1
    (method, seed, command), = fake.calls
    assert (method, seed) == ("PTF-A3C", 2) and "--resume" in command
    done = read_json(run_dir(tmp_path, fig, "PTF-A3C", 2) / "done.json")
    assert done["env_steps"] == 1000 and done["attempts"] == 2
    p = stats.read_progress(run_dir(tmp_path, fig, "PTF-A3C", 2) / "progress.csv")
    assert p["env_steps"].tolist() == sorted(p["env_steps"].tolist())

    fake.calls.clear()
    r = runner.run_figure(fig, tmp_path, log=lines.append, launcher=fake)
    assert r.skipped == 4 and fake.calls == []
    record = read_json(tmp_path / "t" / "sweeps.json")
    assert len(record) == 2 and record[0]["interrupted"] == 1 and record[0]["wall_s"] >= 0
    with open(tmp_path / "t" / "combined.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(r["method"], r["seed"]) for r in rows} == {(m, s) for m in fig.methods
                                                       for s in ("1", "2")}


def test_a_run_without_checkpoint_restarts_and_a_longer_budget_extends(tmp_path):
    fig = _tiny(methods={"A3C": {"algo": "a3c"}}, seeds=1)
    d = run_dir(tmp_path, fig, "A3C", 1)
    _write_progress(d / "progress.csv", [{"env_steps": 0, "wall_s": 1}])  # died at start-up
    fake = FakeLauncher()
    runner.run_figure(fig, tmp_path, log=lambda *_: None, launcher=fake)
    assert "--resume" not in fake.calls[-1][2]
    assert stats.read_progress(d / "progress.csv")["env_steps"][0] == 0
    (d / "checkpoint.pt").write_text("x")
    runner.run_figure(fig, tmp_path, budget=2000, log=lambda *_: None, launcher=fake)
    assert "--resume" in fake.calls[-1][2] and "2000" in fake.calls[-1][2]
    assert read_json(d / "done.json")["budget"] == 2000


def test_a_folder_made_with_other_settings_is_set_aside(tmp_path):
    fig = _tiny(methods={"A3C": {"algo": "a3c"}}, seeds=1)
    fake = FakeLauncher()
    runner.run_figure(fig, tmp_path, log=lambda *_: None, launcher=fake)
    changed = _tiny(methods={"A3C": {"algo": "a3c", "lr": 1e-3}}, seeds=1)
    lines = []
    runner.run_figure(changed, tmp_path, dry_run=True, log=lines.append, launcher=fake)
    assert any("would set it aside" in line for line in lines)
    assert not list((tmp_path / "t" / "a3c").glob("seed1.stale-*"))  # a dry run moves nothing
    assert (tmp_path / "t" / "a3c" / "seed1" / "done.json").exists()
    r = runner.run_figure(changed, tmp_path, log=lambda *_: None, launcher=fake)
    assert r.count("ok") == 1 and len(fake.calls) == 2
    assert list((tmp_path / "t" / "a3c").glob("seed1.stale-*"))
    assert completed(changed, tmp_path, 1000)["A3C"][1]["overrides"]["lr"] == 1e-3


def test_retrained_sources_make_old_option_runs_stale(tmp_path):
    src = tmp_path / "G1.pt"
    src.write_bytes(b"first training")
    fig = _tiny(methods={"PTF-A3C": {"algo": "ptf-a3c", "sources": [str(src)]}}, seeds=1)
    fake = FakeLauncher()
    runner.run_figure(fig, tmp_path / "out", log=lambda *_: None, launcher=fake)
    runner.run_figure(fig, tmp_path / "out", log=lambda *_: None, launcher=fake)
    assert len(fake.calls) == 1
    assert list(completed(fig, tmp_path / "out", 1000)["PTF-A3C"]) == [1]
    src.write_bytes(b"retrained, other weights")
    # Until it is rerun, the report leaves the old curve out: it belongs to other sources.
    assert completed(fig, tmp_path / "out", 1000)["PTF-A3C"] == {}
    assert data.runs_with_old_sources(fig, tmp_path / "out", 1000) == {"PTF-A3C": 1}
    assert "Left out until rerun" in report.figure_section(fig, tmp_path / "out", {},
                                                           image_dir=tmp_path / "img")
    runner.run_figure(fig, tmp_path / "out", log=lambda *_: None, launcher=fake)
    assert len(fake.calls) == 2 and list((tmp_path / "out" / "t" / "ptf-a3c").glob("*.stale-*"))
    assert list(completed(fig, tmp_path / "out", 1000)["PTF-A3C"]) == [1]


def test_identical_runs_of_another_figure_are_reused(tmp_path):
    fake = FakeLauncher()
    runner.run_figure(_tiny("first"), tmp_path, log=lambda *_: None, launcher=fake)
    second = _tiny("second", methods={"A3C": {"algo": "a3c"}, "PPO": {"algo": "ppo"}})
    fake.calls.clear()
    r = runner.run_figure(second, tmp_path, log=lambda *_: None, launcher=fake)
    assert r.count("reused") == 2 and sorted(c[0] for c in fake.calls) == ["PPO", "PPO"]
    done = read_json(run_dir(tmp_path, second, "A3C", 1) / "done.json")
    assert done["figure"] == "second" and "first" in done["reused_from"]


def test_a_longer_run_covers_a_shorter_one_unless_the_budget_sets_a_schedule(tmp_path):
    """A3C's first 1,000 steps of a 2,000-step run are a 1,000-step run; with f or ε on the
    budget clock they are not (f halves at half the budget), so those runs are made afresh."""
    methods = {"A3C": {"algo": "a3c"},
               "PTF f budget": {"algo": "ptf-a3c", "transfer_clock": "budget"},
               "PTF ε budget": {"algo": "ptf-a3c", "epsilon_clock": "budget"}}
    fake = FakeLauncher()
    runner.run_figure(_tiny("long", methods=methods, budget=2000, seeds=1), tmp_path,
                      log=lambda *_: None, launcher=fake)
    fake.calls.clear()
    short = _tiny("short", methods=methods, budget=1000, seeds=1)
    r = runner.run_figure(short, tmp_path, log=lambda *_: None, launcher=fake)
    assert r.count("reused") == 1
    assert sorted(c[0] for c in fake.calls) == ["PTF f budget", "PTF ε budget"]
    assert read_json(run_dir(tmp_path, short, "A3C", 1) / "done.json")["reused_from"]
    # Run again, each is complete as it stands: the short runs are skipped, not redone.
    fake.calls.clear()
    runner.run_figure(short, tmp_path, log=lambda *_: None, launcher=fake)
    assert fake.calls == []


# --- plots and report from synthetic runs --------------------------------------------------
def _synthetic(tmp_path, fig, slopes):
    """Three seeds per method of straight-line curves, finalized as the runner would."""
    for spec in runner.plan(fig, tmp_path, seeds=3):
        slope = slopes[spec.method]
        rows = [{"env_steps": s, "wall_s": s / 100, "discounted_return":
                 min(4.25, slope * s / fig.budget + 0.1 * spec.seed),
                 "option_switch_frequency": 0.5 / (1 + s / 200)}
                for s in range(0, fig.budget + 1, fig.budget // 20)]
        _write_progress(spec.run_dir / "progress.csv", rows)
        runner.finalize(spec, 1.0, 1)


def test_plot_and_report_from_synthetic_runs(tmp_path):
    fig = _tiny(budget=1000)
    _synthetic(tmp_path, fig, {"A3C": 3.0, "PTF-A3C": 8.0})
    png = plot_figure(fig, tmp_path, image_dir=tmp_path / "img")
    assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"

    doc = tmp_path / "docs" / "RESULTS.md"
    write_report(tmp_path, doc, figures=[fig], image_dir=tmp_path / "img")
    text = doc.read_text()
    assert "![t](../img/t.png)" in text and "| PTF-A3C | 3 |" in text and PENDING in text
    assert "Threshold: 90 % of the optimal return 4.25 = 3.825" in text
    assert "| t | – | – | not run yet | – |" in text and "In all: 0m00s of sweeps" in text
    assert "(3/3)" not in text and "| 0/3 |" in text  # A3C never gets there
    doc.write_text(text.replace(f"**Verdict:** {PENDING}", "**Verdict:** holds (n=3)"))
    write_report(tmp_path, doc, figures=[fig], image_dir=tmp_path / "img")
    assert "**Verdict:** holds (n=3)" in doc.read_text()

    switches = Figure(name="t", paper="extra", title="sw", task="grid-g",
                      methods=fig.methods, panels=(("a", ("PTF-A3C",)),), budget=1000, seeds=3,
                      metric="option_switch_frequency")
    assert plot_figure(switches, tmp_path, image_dir=tmp_path / "img2").exists()


def test_the_report_gives_the_defaults_steps_to_a3cs_final_value(tmp_path):
    """Twice A3C's slope reaches A3C's final value in about half its steps, four times in about
    a quarter; each variant of the default is listed, the paper's PTF-A3C is not."""
    fig = _tiny(methods={"A3C": {"algo": "a3c"}, "PTF-A3C default": {"algo": "ptf-a3c"},
                         "PTF-A3C default lr 1e-3": {"algo": "ptf-a3c", "lr": 1e-3},
                         "PTF-A3C": {"algo": "ptf-a3c", "preset": "paper"}},
                budget=1000)
    _synthetic(tmp_path, fig, {"A3C": 3.0, "PTF-A3C default": 6.0,
                               "PTF-A3C default lr 1e-3": 12.0, "PTF-A3C": 6.0})
    text = report.figure_section(fig, tmp_path, {}, doc=tmp_path / "R.md",
                                 image_dir=tmp_path / "img")
    line = next(t for t in text.splitlines() if t.startswith("Steps to A3C's final value"))
    ratios = [float(r) for r in re.findall(r"(\d+\.\d{3})× A3C's", line)]
    assert len(ratios) == 2, line  # the default and its variant; not the paper's PTF-A3C
    assert 0.4 < ratios[0] < 0.6 and 0.15 < ratios[1] < 0.35, line
    assert "PTF-A3C default lr 1e-3" in line
    alone = _tiny(methods={"A3C": {"algo": "a3c"}}, budget=1000)
    assert "Steps to A3C's final" not in report.figure_section(
        alone, tmp_path, {}, doc=tmp_path / "R.md", image_dir=tmp_path / "img")


def test_regenerate_command_is_the_recorded_sweep_behind_the_numbers():
    fig = _tiny(budget=1000)
    tail = " && python -m experiments plot t && python -m experiments report"
    assert regenerate_command(fig) == f"python -m experiments run t --seeds {fig.seeds}" + tail
    records = [{"budget": 1000, "seeds": 5, "command": "python -m experiments run t --seeds 5"},
               {"budget": 1000, "seeds": 2, "command": "python -m experiments run t --seeds 2"},
               {"budget": 500, "seeds": 9, "command": "python -m experiments run t --seeds 9 "
                                                      "--budget 500"}]
    assert regenerate_command(fig, records, 1000) == "python -m experiments run t --seeds 5" + tail
    assert regenerate_command(fig, records, 500).startswith("python -m experiments run t "
                                                            "--seeds 9 --budget 500 && ")
    split = [{"budget": 1000, "seeds": 5, "first_seed": 6,
              "command": "python -m experiments run t --first-seed 6 --seeds 10"}] + records
    assert regenerate_command(fig, split, 1000) == "python -m experiments run t --seeds 5" + tail
    # A sweep of some methods, or a whole one of fewer seeds than were run, reruns only part.
    some = [{"budget": 2000, "seeds": 3, "command": "python -m experiments run t --seeds 3 "
                                                    "--budget 2000 --methods A3C"},
            {"budget": 2000, "seeds": 1, "command": "python -m experiments run t --seeds 1 "
                                                    "--budget 2000"}]
    assert regenerate_command(fig, some, 2000) == ("python -m experiments run t --seeds 3 "
                                                   "--budget 2000" + tail)


def test_the_recorded_command_quotes_a_method_with_spaces(tmp_path, monkeypatch):
    argv = ["run", "fig6", "--seeds", "1", "--methods", "PTF-A3C default", "--dry-run",
            "--out", str(tmp_path)]
    seen = {}
    monkeypatch.setattr(runner, "run_figure", lambda *a, **k: seen.update(k) or
                        runner.SweepReport("fig6", 0, 0, [], 0.0, {}))
    monkeypatch.setattr("sys.argv", ["experiments"] + argv)
    assert cli(argv) == 0
    assert seen["command"].endswith("--methods 'PTF-A3C default' --dry-run --out " +
                                    str(tmp_path))


def test_scaling_measures_throughput_time_to_threshold_and_learner_rate(tmp_path):
    fig = scaling.scaling_figure((1,), budget=1000)
    for spec in runner.plan(fig, tmp_path):
        rows = [{"env_steps": s, "wall_s": 2 + s / 100, "discounted_return": 4.25 * s / 1000}
                for s in range(0, 1001, 100)]
        _write_progress(spec.run_dir / "progress.csv", rows)
        done = runner.finalize(spec, 12.0, 1)
        if spec.uses_options:
            done["counters"] = {"option_updates": 6000, "transitions_received": 1000}
            (spec.run_dir / "done.json").write_text(json.dumps(done))
    rows = {r["method"]: r for r in scaling.measure(fig, tmp_path, 1000)}
    assert rows["A3C"]["sps"] == pytest.approx(100.0)
    assert rows["A3C"]["wall_to_threshold"] == pytest.approx(2 + 9.0)  # 90 % at step 900
    assert rows["A3C"]["steps_to_threshold"] == pytest.approx(900.0, abs=5)
    assert rows["PTF-A3C"]["option_updates_per_s"] == pytest.approx(500.0)  # 6000 / 12 s
    assert rows["PTF-A3C"]["option_updates_per_transition"] == pytest.approx(6.0)
    assert rows["PTF-A3C"]["processes"] == 2 and "| PTF-A3C | 1 | 2 / 2 | 1 | 100 | 1k | 11 (1/1) |" in \
        scaling.table(list(rows.values()), 2)

    doc = tmp_path / "RESULTS.md"
    write_report(tmp_path, doc, figures=[], image_dir=tmp_path / "img")
    assert "**Verdict:** " + PENDING + " <!-- verdict:scaling:1 -->" in doc.read_text()
    doc.write_text(doc.read_text().replace(PENDING, "saturates at 2"))
    write_report(tmp_path, doc, figures=[], image_dir=tmp_path / "img")
    assert "**Verdict:** saturates at 2 <!-- verdict:scaling:1 -->" in doc.read_text()


def test_scaling_rows_and_saturation_note():
    rows = [{"method": "A3C", "workers": w, "processes": w, "sps": s}
            for w, s in ((1, 1000.0), (2, 1900.0), (4, 1950.0))]
    assert "beyond 2 worker(s)" in scaling.saturation_note(rows, 2)
    ptf = [{"method": "PTF-A3C", "workers": w, "processes": w + 1, "sps": s,
            "option_updates_per_s": u} for w, s, u in ((1, 700.0, 4000.0), (2, 1000.0, 500.0))]
    note = scaling.saturation_note(ptf, 2)
    assert "rise up to 2 workers, the most measured" in note and "fall from 4,000 to 500" in note
    fig = scaling.scaling_figure((1, 2), budget=1000)
    assert {m: c["workers"] for m, c in fig.methods.items()} == \
        {"A3C w1": 1, "A3C w2": 2, "PTF-A3C w1": 1, "PTF-A3C w2": 2}


def test_cli_list_and_unknown_figure(capsys):
    assert cli(["list"]) == 0
    assert "fig12" in capsys.readouterr().out
    assert cli(["plot", "fig99"]) == 2


# --- one tiny real sweep ---------------------------------------------------------------------
def test_a_tiny_real_sweep_writes_the_combined_csv_and_a_png(tmp_path):
    fig = Figure(name="tiny", paper="extra", title="tiny", task="grid-g",
                 methods={"A3C": {"algo": "a3c"}, "PPO": {"algo": "ppo"}},
                 panels=(("A3C vs PPO", ("A3C", "PPO")),), budget=3000, seeds=2,
                 optimum=4.25)
    r = runner.run_figure(fig, tmp_path, workers=1, log_every=0.5, log=lambda *_: None)
    assert r.count("ok") == 4, [(o.spec.label, o.detail) for o in r.outcomes]
    with open(tmp_path / "tiny" / "combined.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["method"] for r in rows} == {"A3C", "PPO"}
    assert max(int(r["env_steps"]) for r in rows) >= 3000
    assert plot_figure(fig, tmp_path, image_dir=tmp_path / "img").exists()


def test_the_hypotheses_table_gives_auc_and_final_per_seed(monkeypatch):
    from experiments import hypotheses

    budget = FIGURES["h-grid-gprime"].budget
    x = np.linspace(0, budget, 11)
    monkeypatch.setattr(hypotheses, "load_curves", lambda fig, out, b, metric: {
        "A3C": {1: (x, np.full(11, 0.5 if metric == "success_rate" else 2.0))}})
    (row,) = hypotheses.rows("h-grid-gprime")
    assert row["success_rate"] == pytest.approx((0.5, 0.5))
    assert row["discounted_return"] == pytest.approx((2.0, 2.0))
    assert "| A3C | 1 | 0.500 | 0.500 | 2.000 | 2.000 |" in hypotheses.markdown("h-grid-gprime")


def test_the_scaling_study_runs_on_grid_g_in_its_own_folder():
    from experiments import scaling

    fig = scaling.scaling_figure((1, 2), budget=1000, task="grid-g")
    assert fig.name == "scaling-grid-g" and fig.task == "grid-g"
    assert scaling.scaling_figure((1,)).name == "scaling"
    with pytest.raises(ValueError, match="allowed: grid-gprime, grid-g"):
        scaling.scaling_figure((1,), task="pinball-g")


def test_a_method_on_another_reward_sets_no_threshold():
    """fig8's authors' preset trains on +10 at the goal: its returns would set the threshold
    out of the other methods' reach."""
    from experiments.figures import FIGURES
    from experiments.stats import summarize

    fig8 = FIGURES["fig8"]
    assert fig8.other_scale == ("A3C authors preset", "PTF-A3C authors preset")
    assert FIGURES["h-pinball-g"].other_scale == ()  # success rates: comparable
    assert FIGURES["fig10"].other_scale == ()  # the authors' reacher reward is the paper's
    x = np.linspace(0, 1000, 11)
    runs = {"A3C": {1: (x, x / 1000)}, "A3C authors preset": {1: (x, 10 * x / 1000)}}
    _, thr = summarize(runs, 1000, other_scale=fig8.other_scale)
    _, thr_all = summarize(runs, 1000)
    assert thr < 1 < thr_all
