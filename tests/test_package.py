"""`pip install .` gives a working `ptf` command whose data files (maps, shipped sources) resolve
from the installed package, not from the checkout."""
from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# What the package is built from; copying it keeps the build's droppings out of the checkout.
TREE = ("pyproject.toml", "README.md", "launch.py", "a3c_ptf", "workers", "cluster", "envs",
        "sources")


def _venv_over_this_one(where: Path) -> Path:
    """A venv whose own site-packages comes first, then this interpreter's (torch & co.), so the
    install needs neither the network nor a copy of the dependencies."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where)], check=True)
    py = where / "bin" / "python"
    own = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                         check=True, capture_output=True, text=True).stdout.strip()
    parents = [p for p in site.getsitepackages() + [site.getusersitepackages()] if os.path.isdir(p)]
    Path(own, "_parent_env.pth").write_text("\n".join(parents) + "\n")
    return py


def test_pip_install_gives_a_ptf_command_that_runs_outside_the_checkout(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in TREE:
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy2)(
            ROOT / name, src / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                        if (ROOT / name).is_dir() else {}))
    py = _venv_over_this_one(tmp_path / "venv")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--no-index", str(src)],
                   check=True, cwd=tmp_path, env=env, timeout=300)
    shutil.rmtree(src)  # nothing may still point into the source tree
    work = tmp_path / "elsewhere"
    work.mkdir()
    ptf = tmp_path / "venv" / "bin" / "ptf"

    def run(*args, timeout=120):
        p = subprocess.run([str(ptf), *args], cwd=work, env=env, capture_output=True,
                           text=True, timeout=timeout)
        assert p.returncode == 0, p.stdout + p.stderr
        return p.stdout + p.stderr

    assert "--total-steps" in run("--help")
    where = subprocess.run([str(py), "-c", "import a3c_ptf.sources as s, envs.gridworld as g; "
                            "print(s.SOURCES_DIR); print(g.DATA_DIR)"], cwd=work, env=env,
                           check=True, capture_output=True, text=True).stdout.split()
    assert all(str(tmp_path / "venv") in w and str(ROOT) not in w for w in where), where
    out = run("--evaluate", "default", "--task", "grid-G1", "--episodes", "3")
    assert "success=1.000" in out, out
    run("--algo", "ptf-a3c", "--task", "grid-g", "--workers", "1", "--total-steps", "600",
        "--learning-starts", "100", "--log-every", "0.5", "--run-name", "r", timeout=180)
    assert (work / "runs" / "r" / "policy.pt").exists()
