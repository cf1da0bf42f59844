"""Shared test setup: headless MuJoCo before anything imports dm_control, one torch thread."""
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

import envs  # noqa: E402,F401  (registers the ptf/ ids before dm_control picks a GL backend)

torch.set_num_threads(1)


def pytest_sessionstart(session):
    """numba's cache of the compiled option-value step and of the workers' call-and-return
    filled once, before any run: else every PTF run a test starts on a fresh checkout compiles
    them again in its learner (~8 s of a core) and its workers (~5 s)."""
    try:
        from a3c_ptf import rollout_kernel
        from a3c_ptf.option_kernel import CompiledValueStep
    except ImportError:  # numba is in requirements.txt; tests/test_option_kernel.py skips
        return
    import copy

    rollout_kernel.warm_up()

    from a3c_ptf.networks import OptionNetwork
    from a3c_ptf.option_steps import OptionSteps

    net = OptionNetwork(4, 2)
    CompiledValueStep(OptionSteps(net, copy.deepcopy(net), lr=1e-3)).warm_up(32, 2)
