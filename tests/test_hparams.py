"""Each run is one row of TensorBoard's HPARAMS tab: its configuration and final metrics."""
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import metadata, plugin_data_pb2

from a3c_ptf.config import Config
from workers.hparams import FINAL_RETURN, STEPS_TO_THRESHOLD, steps_to_threshold
from workers.supervisor import train


def _hparams_of(run_dir: Path):
    """(hyper-parameters, metric names, scalar tags) as TensorBoard's hparams plugin reads them."""
    hp, metric_names, tags = {}, set(), {}
    for f in sorted(run_dir.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag, content in acc.PluginTagToContent(metadata.PLUGIN_NAME).items():
            data = plugin_data_pb2.HParamsPluginData.FromString(content)
            if tag == metadata.EXPERIMENT_TAG:
                metric_names |= {m.name.tag for m in data.experiment.metric_infos}
            elif tag == metadata.SESSION_START_INFO_TAG:
                hp.update({k: v.WhichOneof("kind") and getattr(v, v.WhichOneof("kind"))
                           for k, v in data.session_start_info.hparams.items()})
        tags.update({t: acc.Scalars(t) for t in acc.Tags()["scalars"]})
    return hp, metric_names, tags


def test_a_run_writes_its_hparams_and_final_metrics_into_its_own_folder(tmp_path):
    config = Config(algo="a3c", task="grid-G1", workers=1, total_steps=3000, lr=1e-3,
                    logdir=str(tmp_path), run_name="run", log_every=0.2, seed=2)
    assert train(config, quiet=True) == 0
    run = tmp_path / "run"
    assert not [p for p in run.iterdir() if p.is_dir()]  # no sub-run: the run is the row
    hp, metric_names, tags = _hparams_of(run)
    assert hp["algo"] == "a3c" and hp["task"] == "grid-G1" and hp["lr"] == 1e-3
    assert hp["total_steps"] == 3000 and hp["goal"] == "None"
    assert metric_names == {FINAL_RETURN, STEPS_TO_THRESHOLD}
    assert {FINAL_RETURN, STEPS_TO_THRESHOLD} <= set(tags)
    final = tags[FINAL_RETURN][-1]
    assert final.step >= 3000 and -1 < final.value < 5  # grid returns lie in [0, 4.25]
    assert 0 < tags[STEPS_TO_THRESHOLD][-1].value <= 3000 + 32


def test_steps_to_threshold_needs_several_points_above_it(tmp_path):
    csv = tmp_path / "progress.csv"
    values = [0, 9, 0, 0, 0, 4, 4, 4, 4, 4]
    csv.write_text("env_steps,discounted_return\n"
                   + "".join(f"{100 * (i + 1)},{v}\n" for i, v in enumerate(values)))
    assert steps_to_threshold(csv, 3.5) == 1000  # the one spike at 200 is not enough
    assert steps_to_threshold(csv, 5.0) is None
