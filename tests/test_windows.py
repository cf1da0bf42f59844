"""``python -m experiments.windows``: windowed means of a run's progress.csv, checked by hand."""
import math

from experiments import windows

CSV = """env_steps,wall_s,discounted_return,grad_norm
100,1,0.1,
150,2,0.3,2.0
250,3,0.5,4.0
450,4,0.9,6.0
"""


def test_each_window_is_the_mean_of_its_rows_and_empty_windows_are_left_out(tmp_path):
    (tmp_path / "progress.csv").write_text(CSV)
    progress = windows.read_progress(tmp_path / "progress.csv")
    rows = windows.window_means(progress, ["discounted_return", "grad_norm"], 100, 500, 100)
    assert [lo for lo, _ in rows] == [100, 200, 400]  # 300–400 holds no row
    assert rows[0][1][0] == (0.1 + 0.3) / 2 and rows[0][1][1] == 2.0  # the blank is skipped
    assert rows[1][1] == [0.5, 4.0] and rows[2][1] == [0.9, 6.0]


def test_a_window_without_a_metric_value_is_nan(tmp_path):
    (tmp_path / "progress.csv").write_text(CSV)
    progress = windows.read_progress(tmp_path / "progress.csv")
    (lo, (value,)), = windows.window_means(progress, ["grad_norm"], 100, 150, 50)
    assert lo == 100 and math.isnan(value)


def test_the_command_prints_the_table_and_bad_input_is_one_line(tmp_path, capsys):
    (tmp_path / "progress.csv").write_text(CSV)
    assert windows.main([str(tmp_path), "--window", "200", "--metrics", "discounted_return"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2].split() == ["0", "0.200"] and out[3].split() == ["200", "0.500"]
    assert windows.main([str(tmp_path), "--metrics", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no column nope" in err[0] and "grad_norm" in err[0]
    assert windows.main([str(tmp_path / "missing")]) == 2
    assert "no progress.csv" in capsys.readouterr().err
