"""The shipped sources meet their bar (docs/SOURCES.md) on their own tasks; on the changed map W′
they mostly fail (what fig5 asks PTF to cope with). Measured by sources/train.py's own success
measure."""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# sources/ is a folder of files, not a package: load the script without putting it on sys.path.
_spec = importlib.util.spec_from_file_location("sources_train", ROOT / "sources" / "train.py")
_train = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_train)
BAR, measure = _train.BAR, _train.measure


def test_a_grid_source_meets_the_bar_on_W_and_mostly_fails_on_W_prime():
    path = ROOT / "sources" / "grid-G3.pt"
    assert measure(path, "grid-G3") >= BAR["grid"]
    assert measure(path, "grid-G3", layout="W_prime") < 0.5
