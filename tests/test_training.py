"""End-to-end: short multi-process A3C runs write the tags, checkpoints, and resume from them."""
from a3c_ptf.checkpoint import load_checkpoint
from a3c_ptf.config import Config
from tests.tb import scalars
from workers.supervisor import train

A3C_TAGS = {"charts/discounted_return", "charts/episodic_return", "charts/episodic_length",
            "charts/SPS", "losses/policy_loss", "losses/value_loss", "losses/entropy"}


def _config(tmp_path, **kw):
    base = dict(algo="a3c", task="grid-G1", workers=2, total_steps=4000, logdir=str(tmp_path),
                run_name="run", log_every=0.3, checkpoint_every=1.0, seed=3)
    return Config(**{**base, **kw})


def test_two_worker_run_writes_tags_and_a_checkpoint_that_resume_continues(tmp_path):
    assert train(_config(tmp_path), quiet=True) == 0
    run = tmp_path / "run"
    tags = scalars(run)
    assert A3C_TAGS <= set(tags), A3C_TAGS - set(tags)
    ckpt, _ = load_checkpoint(run)
    first = ckpt["counters"]
    # Both workers stop at the budget, overshooting by at most one rollout each.
    assert 4000 <= first["env_steps"] <= 4000 + 2 * 32
    assert first["updates"] >= 4000 // 32 and first["episodes"] > 0
    assert (run / "policy.pt").exists() and (run / "progress.csv").exists()

    resumed = Config.from_dict({**ckpt["config"], "total_steps": 8000})
    assert train(resumed, resume=str(run), quiet=True) == 0
    ckpt2, _ = load_checkpoint(run)
    assert ckpt2["counters"]["env_steps"] >= 8000
    assert ckpt2["counters"]["updates"] > first["updates"]
    # The Adam step count went on from the saved one (lock-free increments may lose a few).
    step = next(iter(ckpt2["optimizer"]["state"].values()))["step"]
    assert float(step) >= 0.9 * ckpt2["counters"]["updates"]  # Hogwild may lose a few
    steps = [s for s, _ in scalars(run)["charts/SPS"]]
    assert max(steps) >= 8000 and min(s for s in steps if s > first["env_steps"]) > first["env_steps"]


def test_one_worker_runs_with_the_same_seed_end_with_the_same_weights(tmp_path):
    # With one worker nothing races: the seed fixes the initial weights, the env, the actions.
    def final_actor(name, seed):
        assert train(_config(tmp_path, workers=1, total_steps=1500, run_name=name, seed=seed),
                     quiet=True) == 0
        return load_checkpoint(tmp_path / name)[0]["actor"]

    a, b, c = final_actor("a", 5), final_actor("b", 5), final_actor("c", 6)
    assert all(a[k].equal(b[k]) for k in a)
    assert not all(a[k].equal(c[k]) for k in a)
