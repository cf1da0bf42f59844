"""--preset: the paper's text and the authors' configuration as defaults that flags override."""
import json
from pathlib import Path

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


def test_the_paper_preset_is_the_papers_text_and_the_config_fields_defaults():
    """The figures' methods are over the paper's preset, and their stored runs were made when it
    was launch.py's default (experiments/runner.py): every field the paper's text sets has its
    value as the Config field's default."""
    c = _config("--preset", "paper", "--task", "grid-g")
    assert all(getattr(c, k) == v for k, v in PAPER.items())
    assert c == Config(task="grid-g", workers=Config().workers, preset="paper")
    assert {k: getattr(Config(), k) for k in PAPER} == PAPER
    with pytest.raises(ValueError, match="allowed: default, paper, authors"):
        preset_values("nope", "grid", "a3c")


def test_the_default_is_the_papers_but_for_ptf_a3c_on_the_three_domains():
    """docs/TRANSFER.md, "The default": the self option on the grid, the relative scale with the
    primitive options on pinball (for PTF-A3C λ = 0.3, the budget clock, a termination batch of
    512, lr 2e-3 annealed to 0), the authors' configuration (not its budget) on reacher."""
    for algo in ("a3c", "ppo", "ptf-ppo", "caps"):
        for domain in ("grid", "pinball", "reacher", None):
            if (algo, domain) != ("ptf-ppo", "pinball"):
                assert preset_values("default", domain, algo) == {}
    ptf_a3c = preset_values("default", "pinball", "ptf-a3c")
    assert preset_values("default", "pinball", "ptf-ppo") == \
        {k: v for k, v in ptf_a3c.items() if k in ("transfer_scale", "sources")}
    assert _config("--algo", "a3c", "--task", "grid-g") == \
        Config(algo="a3c", task="grid-g", workers=Config().workers)
    assert preset_values("default", None, "ptf-a3c") == {}
    assert preset_values("default", "grid", "ptf-a3c") == {"self_option": True}
    main_job = _config("--workers", "2", "--env", "pinball")
    assert (main_job.algo, main_job.transfer_scale, main_job.imitation_coef,
            main_job.transfer_clock, main_job.termination_batch, main_job.lr,
            main_job.lr_anneal) == ("ptf-a3c", "relative", 0.3, "budget", 512, 2e-3, "linear")
    assert _config("--task", "pinball-g", "--lr", "3e-4").lr == 3e-4  # a flag still wins
    names = [Path(s).name for s in main_job.sources]
    assert names == ["pinball-G1.pt", "pinball-G2.pt", "pinball-G3.pt", "pinball-x+.pt",
                     "pinball-y+.pt", "pinball-x-.pt", "pinball-y-.pt", "pinball-null.pt"]
    assert all(Path(s).is_file() for s in main_job.sources)
    assert _config("--env", "pinball", "--sources", "sources/pinball-G1.pt").sources == \
        ["sources/pinball-G1.pt"]  # an explicit flag wins
    reacher = _config("--task", "reacher-T")
    authors = _config("--task", "reacher-T", "--preset", "authors")
    assert (reacher.hidden, reacher.lr, reacher.imitation_coef, reacher.option_q_tanh) == \
        (256, 1e-4, 0.001, True)
    assert (reacher.total_steps, reacher.total_episodes) == \
        (Config().total_steps, Config().total_episodes)
    differ = {k for k in vars(reacher) if getattr(reacher, k) != getattr(authors, k)}
    assert differ == {"preset", "total_steps", "total_episodes"}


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
