#!/usr/bin/env python3
"""Soak test: a long PTF-A3C run with a worker SIGKILLed on a schedule; prints its figures.

  python benchmarks/soak.py                        # 30 min, pinball, 2 workers, a kill / 5 min
  python benchmarks/soak.py --minutes 10 --kill-every 120 -- --env grid --workers 2

It starts ``nice -n 5 python launch.py --workers 2 --env pinball --logdir LOGDIR
--total-steps 10**9`` (arguments after ``--`` replace the run's), finds the processes through
the run folder's ``children.json``, SIGKILLs ``worker-0``, ``worker-1``, … in turn every
``--kill-every`` seconds, and samples every process's resident memory (VmRSS from
/proc/PID/status) and the global step counter every ``--sample-every`` seconds into
``LOGDIR/soak.csv``. At the end it stops the run with SIGINT and prints: steps done, restarts,
the stop's duration and exit status, and each process's RSS after the first minute and at the
end. Linux only (/proc).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RUN = ["--workers", "2", "--env", "pinball", "--total-steps", "10**9"]


def rss_kib(pid: int) -> dict[str, int] | None:
    """VmRSS and its anonymous part (RssAnon: not the shared-memory tensors) in KiB."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    out = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssShmem"):
            out[key] = int(value.split()[0])
    return out


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def last_steps(run_dir: Path) -> int:
    try:
        rows = list(csv.DictReader((run_dir / "progress.csv").open()))
    except OSError:
        return 0
    return int(rows[-1]["env_steps"]) if rows else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--kill-every", type=float, default=300.0, help="seconds between SIGKILLs")
    p.add_argument("--sample-every", type=float, default=30.0)
    p.add_argument("--warmup", type=float, default=60.0, help="seconds before the first RSS")
    p.add_argument("--logdir", default="/tmp/soak")
    p.add_argument("run", nargs="*", help="launch.py arguments (after --)")
    args = p.parse_args()

    logdir = Path(args.logdir)
    logdir.mkdir(parents=True, exist_ok=True)
    name = f"soak_{int(time.time())}"
    run_dir = logdir / name
    cmd = ["nice", "-n", "5", sys.executable, str(ROOT / "launch.py"), *(args.run or DEFAULT_RUN),
           "--logdir", str(logdir), "--run-name", name]
    print("running:", " ".join(cmd), flush=True)
    out = (logdir / f"{name}.out").open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        return soak(args, proc, run_dir, logdir / f"{name}.out")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def soak(args, proc, run_dir: Path, out_path: Path) -> int:
    t0 = time.monotonic()
    while read_json(run_dir / "children.json") is None:
        if proc.poll() is not None or time.monotonic() - t0 > 300:
            print(out_path.read_text()[-2000:])
            raise SystemExit("the run did not start")
        time.sleep(0.5)
    started = time.monotonic()
    end = started + 60 * args.minutes
    next_kill = started + args.kill_every
    next_sample = started
    kills, samples, first, kill_no = [], [], None, 0
    with (run_dir.parent / "soak.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "env_steps", "process", "pid", "VmRSS_KiB", "RssAnon_KiB",
                    "RssShmem_KiB"])
        while time.monotonic() < end and proc.poll() is None:
            now = time.monotonic()
            info = read_json(run_dir / "children.json") or {}
            pids = {"supervisor": info.get("supervisor"), **info.get("children", {})}
            if now >= next_sample:
                steps = last_steps(run_dir)
                snap = {n: rss_kib(pid) for n, pid in pids.items() if pid}
                for n, r in snap.items():
                    if r:
                        w.writerow([round(now - started), steps, n, pids[n], r.get("VmRSS"),
                                    r.get("RssAnon"), r.get("RssShmem")])
                f.flush()
                samples.append((now - started, steps, snap))
                if first is None and now - started >= args.warmup:
                    first = samples[-1]
                next_sample += args.sample_every
            if now >= next_kill:
                workers = sorted(n for n in pids if n.startswith("worker"))
                victim = workers[kill_no % len(workers)]
                try:
                    os.kill(pids[victim], signal.SIGKILL)
                    kills.append((round(now - started), victim, pids[victim]))
                    print(f"[{now - started:6.0f}s] SIGKILL {victim} (pid {pids[victim]})",
                          flush=True)
                except ProcessLookupError:
                    pass
                kill_no += 1
                next_kill += args.kill_every
            time.sleep(0.5)
        # The figures at the end, then a clean stop.
        info = read_json(run_dir / "children.json") or {}
        pids = {"supervisor": info.get("supervisor"), **info.get("children", {})}
        last = (time.monotonic() - started, last_steps(run_dir),
                {n: rss_kib(pid) for n, pid in pids.items() if pid})
    crashed = proc.poll()
    sent = time.monotonic()
    if crashed is None:
        proc.send_signal(signal.SIGINT)
    code = proc.wait(60)
    stop_s = time.monotonic() - sent
    text = out_path.read_text()

    print(f"\nsoak of {last[0] / 60:.1f} min: {last[1]:,} env steps "
          f"({last[1] / max(last[0], 1):,.0f} steps/s), {len(kills)} SIGKILLs, "
          f"restarts {info.get('restarts')}")
    print(f"stop: {'SIGINT' if crashed is None else f'the run had ended by itself ({crashed})'}"
          f" → exit {code} after {stop_s:.1f} s")
    print(f"restarted in the log: {text.count('died (exit code -9')}; "
          f"'crashed'/'error' lines: {text.count('crashed') + text.count('error:')}")
    if first is not None:
        print(f"\nresident memory (VmRSS, MiB) at {first[0]:.0f} s and at {last[0]:.0f} s:")
        for n in sorted(set(first[2]) | set(last[2])):
            a, b = first[2].get(n), last[2].get(n)
            if a and b:
                growth = 100 * (b["VmRSS"] - a["VmRSS"]) / a["VmRSS"]
                print(f"  {n:15s} {a['VmRSS'] / 1024:8.1f} → {b['VmRSS'] / 1024:8.1f}  "
                      f"({growth:+5.1f} %; anonymous {a['RssAnon'] / 1024:.1f} → "
                      f"{b['RssAnon'] / 1024:.1f})")
    print(f"samples: {run_dir.parent / 'soak.csv'}; run log: {out_path}")
    return 0 if crashed is None and code == 130 else 1


if __name__ == "__main__":
    sys.exit(main())
