"""numba's JIT made ready in the forkserver, before it forks the children of a run that compiles
(PTF, Deep-CAPS: the option learner's steps and the workers' rollout calls).

Importing this module compiles (or loads from its cache) one trivial function. numba sets up its
JIT on a process's first compiled call, ≈ 0.45 s of CPU, and a child forked from a server that
has done it inherits the result. Without it every child does it on its own, at the start of the
run: a PTF-A3C run with 2 workers is 3 children on a 2-core machine, all doing it at once.
A run without compiled code (A3C, PPO) does not preload this module and pays nothing.
"""
from numba import njit


@njit(cache=True)
def _first_call(x):
    return x + 1


_first_call(1)
