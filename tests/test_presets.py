"""--preset: the paper's text and the authors' configuration as defaults that flags override."""
import json

import pytest

import launch
from a3c_ptf.config import Config
from a3c_ptf.presets import PAPER, preset_values
from workers.supervisor import train


def _config(*argv):
    return launch.config_from_args(launch.build_parser().parse_args(list(argv)))


def test_the_authors_preset_sets_each_domains_values_and_flags_override_them():
    c = _config("--preset", "authors", "--task", "pinball-g", "--lr", "1e-3")
    assert (c.reward, c.imitation_coef, c.xi, c.transfer_weight, c.f_decay, c.double_max) == \
        ("sparse", 0.0005, "adaptive", "time", 0.0005, True)
    assert (c.hidden, c.hidden_layers, c.option_hidden, c.option_layers, c.activation) == \
        (100, 1, 20, 1, "relu6")
    assert (c.termination_updates, c.learning_starts, c.log_prob_of, c.total_episodes) == \
        ("transition", 10_000, "clipped", 20_000)
    assert c.lr == 1e-3  # the explicit flag wins over the preset's 3e-4
    reacher = _config("--preset", "authors", "--algo", "ptf-ppo", "--task", "reacher-T")
    assert (reacher.imitation_coef, reacher.hidden, reacher.option_batch, reacher.epsilon_decay,
            reacher.reward) == (0.001, 256, 16, 1e-2, None)
    assert _config("--preset", "authors", "--algo", "ptf-ppo", "--task", "grid-g").imitation_coef == 1.0


def test_the_paper_preset_is_the_papers_text_and_default_changes_nothing():
    c = _config("--preset", "paper", "--task", "grid-g")
    assert all(getattr(c, k) == v for k, v in PAPER.items())
    assert preset_values("default", "grid", "ptf-a3c") == {}
    assert _config("--task", "grid-g") == Config(task="grid-g", workers=Config().workers)
    with pytest.raises(ValueError, match="allowed: default, paper, authors"):
        preset_values("nope", "grid", "a3c")


def test_the_default_is_the_papers_preset_so_the_figures_share_its_runs():
    """The figures' paper-preset panel is their A3C vs PTF-A3C panel (experiments/figures.py):
    true while every field the paper's text sets has its value in the default config."""
    default = Config()
    assert {k: getattr(default, k) for k in PAPER} == PAPER


def test_a_run_records_its_preset_and_stops_at_its_episode_budget(tmp_path):
    """An authors-preset grid run (1 × 100 relu6 nets, 1 × 20 option net) ends by episodes."""
    c = _config("--preset", "authors", "--task", "grid-g", "--workers", "1", "--total-episodes",
                "30", "--learning-starts", "200", "--logdir", str(tmp_path), "--run-name", "r")
    assert train(c, quiet=True) == 0
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert saved["preset"] == "authors" and saved["hidden_layers"] == 1
    from a3c_ptf.checkpoint import load_checkpoint
    counters = load_checkpoint(tmp_path / "r")[0]["counters"]
    assert 30 <= counters["episodes"] <= 31 and counters["env_steps"] <= 31 * 100


def test_a_reward_that_the_domain_lacks_is_one_line(capsys):
    code = launch.main(["--task", "grid-g", "--reward", "sparse", "--total-steps", "10"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "allowed: paper" in err[0]
