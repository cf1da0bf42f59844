"""Shared test setup: headless MuJoCo before anything imports dm_control, one torch thread."""
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

import envs  # noqa: E402,F401  (registers the ptf/ ids before dm_control picks a GL backend)

torch.set_num_threads(1)
