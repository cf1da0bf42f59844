#!/usr/bin/env python3
"""Whether a busy process on another CPU slows this one: what "the learner on the other core"
costs a worker on this machine.

  python benchmarks/core_sharing.py [--rounds 4] [--cpu 0] [--other 1]

A fixed piece of work like a worker's (small matrix products and Python-level loops) runs pinned
to ``--cpu``, alone, then beside a busy loop pinned to ``--other``, then beside a loop of random
reads from a 24 MB array (a replay buffer's pattern), ``--rounds`` times in turn; printed: each
one's seconds and their medians as multiples of "alone". Where the two CPUs share a physical
core's resources, a busy neighbour slows the timed work (docs/BENCHMARKS.md: 1.30× and 1.37×
on the 2-core dev machine), and a PTF run, its option learner busy on the other CPU, may pay
that in worker steps that A3C's run, with that CPU idle, does not.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

NEIGHBOURS = {
    "busy loop": "while True: pass",
    "random reads": ("import numpy as np\nb = np.random.rand(3_000_000)\n"
                     "i = np.random.randint(0, 3_000_000, 4096)\n"
                     "while True:\n    b[i].sum()\n    np.random.shuffle(i)"),
}


def work(repeats: int = 20_000) -> float:
    """Seconds of a fixed worker-like load: 64×64 products and short Python loops."""
    a = np.random.default_rng(0).random((64, 64), dtype=np.float32)
    t0 = time.perf_counter()
    total = 0.0
    for _ in range(repeats):
        total += float((a @ a)[0, 0])
        _ = [j * j for j in range(30)]
    return time.perf_counter() - t0


def beside(code: str, cpu: int) -> subprocess.Popen:
    """A neighbour process running ``code`` pinned to ``cpu``."""
    return subprocess.Popen([sys.executable, "-c",
                             f"import os\nos.sched_setaffinity(0, {{{cpu}}})\n{code}"])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--cpu", type=int, default=0, help="the CPU the timed work runs on")
    p.add_argument("--other", type=int, default=1, help="the CPU the neighbour runs on")
    ns = p.parse_args()
    cpus = os.sched_getaffinity(0)
    if ns.cpu not in cpus or ns.other not in cpus or ns.cpu == ns.other:
        p.error(f"--cpu and --other must be two different CPUs of {sorted(cpus)}")
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (start)")
    os.sched_setaffinity(0, {ns.cpu})
    seconds = {"alone": [], **{name: [] for name in NEIGHBOURS}}
    for _ in range(ns.rounds):
        seconds["alone"].append(work())
        for name, code in NEIGHBOURS.items():
            neighbour = beside(code, ns.other)
            try:
                time.sleep(0.3)  # the neighbour's start-up is not what is measured
                seconds[name].append(work())
            finally:
                neighbour.kill()
                neighbour.wait()
    alone = statistics.median(seconds["alone"])
    for name, values in seconds.items():
        median = statistics.median(values)
        print(f"{name:>13}: {' '.join(f'{v:.3f}' for v in values)} s  median {median:.3f} s "
              f"({median / alone:.2f}× alone)")
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
