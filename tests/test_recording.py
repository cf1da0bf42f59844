"""--evaluate ... --record out.gif: an animated GIF of the episodes in each of the three domains."""
import imageio.v3 as iio
import numpy as np
import pytest

import launch
from workers.recording import MAX_FRAMES, MAX_SIDE, GifRecorder


@pytest.mark.parametrize("task", ["grid-G1", "pinball-G1", "reacher-R1"])
def test_each_domain_records_a_small_animated_gif(tmp_path, capsys, task):
    out = tmp_path / "sub" / f"{task}.gif"
    assert launch.main(["--evaluate", "default", "--task", task, "--episodes", "1",
                        "--record", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "success=1.000" in printed and f"recorded {out}" in printed
    frames = iio.imread(out, index=None)
    assert 10 <= len(frames) <= MAX_FRAMES and max(frames.shape[1:3]) <= MAX_SIDE
    assert len({f.tobytes() for f in frames}) > 5  # it moves
    assert out.stat().st_size < 1_000_000


def test_a_long_evaluation_is_thinned_evenly_not_truncated(tmp_path):
    class Counter:  # an env whose frame at step k shows the number k
        metadata = {"render_fps": 10}
        k = 0

        def render(self):
            return np.full((8, 8, 3), self.k, np.uint8)

    env = Counter()
    rec = GifRecorder(env, tmp_path / "long.gif", max_frames=10)
    for env.k in range(95):
        rec()
    frames = iio.imread(rec.save(), index=None)
    shown = [int(f[0, 0, 0]) for f in frames]
    assert len(frames) <= 10 and shown[0] == 0 and shown[-1] > 60  # the end is still there
    assert len(set(np.diff(shown))) == 1  # evenly spaced


@pytest.mark.parametrize("argv, message", [
    (["--evaluate", "default", "--task", "grid-G1", "--record", "out.mp4"], "ending in .gif"),
    (["--task", "grid-G1", "--record", "out.gif"], "--record goes with --evaluate"),
])
def test_bad_record_requests_fail_in_one_line(tmp_path, capsys, argv, message):
    assert launch.main([*argv, "--logdir", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
