"""The shipped sources meet SPEC §7's bar on their own tasks; on the changed map W′ they mostly fail
(what fig5 asks PTF to cope with). Measured by sources/train.py's own success measure."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "sources"))

from train import BAR, measure  # noqa: E402


def test_a_grid_source_meets_the_bar_on_W_and_mostly_fails_on_W_prime():
    path = ROOT / "sources" / "grid-G3.pt"
    assert measure(path, "grid-G3") >= BAR["grid"]
    assert measure(path, "grid-G3", layout="W_prime") < 0.5
