"""The Ray backend (cluster/backend.py): the same workers and tags over a Ray cluster.

Small local Ray instances (a few logical CPUs) and tiny step budgets; one test starts a real
two-node cluster on this machine with ``ray start``, on 127.0.0.1 only, and stops exactly its
own processes (``ray stop --force`` would also end any other Ray running here).
A missing Ray fails these tests (CI installs it): ``pip install -r requirements-ray.txt``.
"""
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

# Before Ray's first import: no usage reports, and a local instance on 127.0.0.1 only.
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

try:
    import ray
except ImportError:  # a failure, never a skip: the backend is part of the project
    ray = None

from a3c_ptf.checkpoint import load_checkpoint  # noqa: E402
from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.shared import SharedAdam  # noqa: E402
from tests.fakes import fake_sources  # noqa: E402
from tests.tb import scalars  # noqa: E402
from tests.test_ptf_processes import PTF_TAGS  # noqa: E402
from tests.test_training import A3C_TAGS  # noqa: E402
from workers.common import build_models  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OBS = 53
#: The keys of a local-backend checkpoint (workers/supervisor.py, Supervisor.checkpoint).
CHECKPOINT_KEYS = {"format", "config", "actor", "critic", "optimizer", "counters", "source_paths",
                   "observation_space", "action_space", "saved_at"}


def _need_ray():
    if ray is None:
        pytest.fail("Ray is not installed; the Ray backend's tests need it: "
                    "pip install -r requirements-ray.txt", pytrace=False)


@pytest.fixture(scope="module", autouse=True)
def _ray_down_at_the_end():
    yield
    if ray is not None:
        ray.shutdown()


@pytest.fixture
def local_ray():
    """One small local Ray instance, shared by the tests that ask for it."""
    _need_ray()
    if not ray.is_initialized():
        ray.init(num_cpus=4, include_dashboard=False, object_store_memory=128 << 20,
                 log_to_driver=False, logging_level="WARNING")
    return ray


def _config(tmp_path, **kw):
    base = dict(algo="a3c", task="grid-gprime", workers=2, total_steps=4000, backend="ray",
                logdir=str(tmp_path), run_name="run", log_every=0.3, checkpoint_every=1.0, seed=3)
    return Config(**{**base, **kw})


def _actors(run) -> dict:
    return json.loads((run / "ray_actors.json").read_text())


# --- the parameter server and the seams' arithmetic, in one process -------------------------
def test_the_server_applies_a_gradient_as_adam_would_and_adds_the_counts():
    _need_ray()
    from cluster.actors import ParameterServer
    from cluster.seams import flat_gradients, flat_parameters, load_flat_

    cfg = Config(algo="a3c", task="grid-gprime")
    env = gym.make("ptf/GridWorld-v0")
    torch.manual_seed(0)
    actor, critic = build_models(cfg, env.observation_space, env.action_space)
    ps = ParameterServer(cfg.to_dict(), env.observation_space, env.action_space,
                         {"actor": actor.state_dict(), "critic": critic.state_dict()})
    params = list(actor.parameters()) + list(critic.parameters())
    reference = SharedAdam(params, lr=cfg.lr)
    obs = torch.rand(5, OBS)
    loss = -actor(obs).log_prob(torch.zeros(5, dtype=torch.long)).mean() + \
        critic(obs).pow(2).mean()
    loss.backward()
    grads, missing = flat_gradients(params)
    assert missing == [] and grads.shape == (sum(p.numel() for p in params),)
    weights, counters, stop = ps.push(grads, missing, {"env_steps": 32, "updates": 1})
    reference.step()
    np.testing.assert_allclose(weights, flat_parameters(params), rtol=0, atol=1e-7)
    assert counters["env_steps"] == 32 and counters["updates"] == 1 and not stop
    assert counters["learning_start_episode"] == -1
    # A missing gradient leaves its parameter alone (Adam skips a None grad).
    before = flat_parameters(ps.params)
    zero = np.zeros_like(grads)
    ps.push(zero + 1.0, list(range(len(ps.params))), {})
    np.testing.assert_array_equal(flat_parameters(ps.params), before)
    # The state has the local backend's layout: it loads into the local models and SharedAdam.
    state = ps.state()
    a2, c2 = build_models(cfg, env.observation_space, env.action_space)
    a2.load_state_dict(state["actor"])
    c2.load_state_dict(state["critic"])
    SharedAdam(list(a2.parameters()) + list(c2.parameters()), lr=cfg.lr).load_state_dict(
        state["optimizer"])
    load_flat_(list(a2.parameters()) + list(c2.parameters()), weights)
    np.testing.assert_array_equal(flat_parameters(list(a2.parameters()) + list(c2.parameters())),
                                  weights)


class _FakeHandle:
    """Stands in for a Ray actor handle: ``h.method.remote(*a)`` calls the method at once."""

    def __init__(self, obj):
        self._obj = obj

    def __getattr__(self, name):
        method = getattr(self._obj, name)
        return type("M", (), {"remote": staticmethod(method)})


def test_the_learner_drops_and_counts_a_batch_its_full_queue_cannot_take():
    _need_ray()
    from cluster.actors import OptionLearnerActor, ParameterServer, initial_counters

    cfg = Config(algo="ptf-a3c", task="grid-gprime", option_queue_size=2)
    env = gym.make("ptf/GridWorld-v0")
    ps = ParameterServer(cfg.to_dict(), env.observation_space, env.action_space)
    learner = OptionLearnerActor(cfg.to_dict(), 2, OBS, (), True, None, _FakeHandle(ps), None)
    rng = np.random.default_rng(0)
    batch = (rng.random((4, OBS), dtype=np.float32), np.zeros(4, np.int64),
             np.zeros(4, np.float32), rng.random((4, OBS), dtype=np.float32),
             np.zeros(4, np.float32), np.zeros(4, np.int64), np.ones((4, 2), np.float32))
    assert [learner.push(batch) for _ in range(3)] == [True, True, False]
    learner.ctx.counters.flush()
    assert ps.counters["batches_dropped"] == 1
    assert learner.learner.drain() == 2 and learner.learner.buffer.size == 8
    version, flat = learner.pull(-1)
    assert version == 0 and flat is not None and learner.pull(0) == (0, None)
    assert initial_counters().keys() == ps.counters.keys()


def test_without_ray_the_backend_says_how_to_install_it(monkeypatch):
    from cluster.backend import import_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # what a missing package looks like
    with pytest.raises(ValueError, match="pip install -r requirements-ray.txt"):
        import_ray(None)


def test_a_cluster_too_small_for_the_run_is_one_clear_line(tmp_path, local_ray):
    from cluster.backend import train_ray

    cfg = _config(tmp_path, algo="ptf-a3c", workers=3, sources=fake_sources(tmp_path, names=("a", "b")))
    with pytest.raises(ValueError, match="has 4 CPUs; this run needs 5"):
        train_ray(cfg, quiet=True)
    with pytest.raises(ValueError, match="runs a3c and ptf-a3c"):
        train_ray(_config(tmp_path, algo="ppo"), quiet=True)
    with pytest.raises(ValueError, match="no Ray cluster answers"):
        from cluster.backend import _check_reachable

        _check_reachable(f"127.0.0.1:{_free_port()}")


# --- runs on a local Ray instance -----------------------------------------------------------
def test_ptf_a3c_on_ray_writes_the_local_tags_and_counts_every_step(tmp_path, local_ray):
    from cluster.backend import train_ray

    cfg = _config(tmp_path, algo="ptf-a3c", total_steps=8000, sources=fake_sources(tmp_path, names=("a", "b")),
                  learning_starts=300, seed=5)
    assert train_ray(cfg, quiet=True) == 0
    run = tmp_path / "run"
    tags = scalars(run)
    assert (A3C_TAGS | PTF_TAGS) <= set(tags), (A3C_TAGS | PTF_TAGS) - set(tags)
    assert all(0.9 < v <= 0.9976 for _, v in tags["ptf/f"])
    shares = [tags[f"ptf/option_share/{n}"][-1][1] for n in "ab"]
    assert abs(sum(shares) - 1) < 1e-5
    # The global step counter is the sum of what the workers pushed, and it is in the checkpoint.
    info = _actors(run)
    workers = info["workers"]
    assert [w["status"] for w in workers] == ["finished", "finished"]
    ckpt, _ = load_checkpoint(run)
    counters = ckpt["counters"]
    assert counters["env_steps"] == sum(w["env_steps"] for w in workers) == \
        info["counters"]["env_steps"]
    assert counters["updates"] == sum(w["updates"] for w in workers) == counters["batches_pushed"]
    assert 8000 <= counters["env_steps"] <= 8000 + 2 * 32
    assert counters["transitions_received"] <= counters["env_steps"]
    assert counters["option_updates"] > 0 and counters["learning_start_episode"] >= 0
    assert set(ckpt) == CHECKPOINT_KEYS | {"option_network"}
    assert float(next(iter(ckpt["optimizer"]["state"].values()))["step"]) == counters["updates"]


def _run_and_kill_at(cfg, steps: int, kill, join_s: float) -> tuple[int | None, int]:
    """``train_ray(cfg)`` in a thread; once the parameter server counts ``steps`` env steps,
    ``kill(parameter_server)``. Returns (the run's exit code, the steps seen at the kill)."""
    from cluster.backend import train_ray

    result = {}
    thread = threading.Thread(target=lambda: result.update(rc=train_ray(cfg, quiet=True)))
    thread.start()
    try:
        deadline = time.monotonic() + 120
        seen = None
        while seen is None and time.monotonic() < deadline and thread.is_alive():
            try:
                ps = ray.get_actor("run/parameter-server")
                counters, _ = ray.get(ps.snapshot.remote(), timeout=10)
            except (ValueError, ray.exceptions.GetTimeoutError):  # not (yet) started
                counters = {"env_steps": 0}
            if counters["env_steps"] >= steps:
                kill(ps)
                seen = counters["env_steps"]
            time.sleep(0.05)
        assert seen is not None, "never saw the run going"
    finally:
        thread.join(join_s)
    return result.get("rc"), seen


def test_a_killed_worker_actor_is_replaced_and_its_successor_takes_the_steps_on(tmp_path,
                                                                                 local_ray):
    cfg = _config(tmp_path, workers=1, total_steps=20000)
    rc, steps_at_kill = _run_and_kill_at(
        cfg, 500, lambda ps: ray.kill(ray.get_actor("run/worker-0.0")), join_s=180)
    assert rc == 0 and steps_at_kill < 20000
    run = tmp_path / "run"
    assert [v for _, v in scalars(run)["system/worker_restarts"]] == [1]
    workers = _actors(run)["workers"]
    assert [(w["restart"], w["status"]) for w in workers] == [(0, "died"), (1, "finished")]
    ckpt, _ = load_checkpoint(run)
    # One worker only: every step after the kill is the replacement's.
    total = ckpt["counters"]["env_steps"]
    assert total >= 20000
    # The global counter is exact: what the replacement did not push, the killed worker did;
    # that is what the test saw before the kill plus the rollouts that ray.kill took to land.
    assert steps_at_kill <= total - workers[1]["env_steps"] <= steps_at_kill + 1000


def test_a_lost_parameter_server_ends_the_run_with_the_drivers_last_copy(tmp_path, local_ray):
    cfg = _config(tmp_path, workers=1, total_steps=10**7, log_every=0.2)
    rc, killed_at = _run_and_kill_at(cfg, 3000, ray.kill, join_s=120)
    assert rc == 1
    ckpt, _ = load_checkpoint(tmp_path / "run")
    # The driver's copy, taken at a log point (every 0.2 s) before the loss.
    assert 0 < ckpt["counters"]["env_steps"] <= killed_at + 1000
    assert set(ckpt) == CHECKPOINT_KEYS
    assert "system/worker_restarts" not in scalars(tmp_path / "run")


def test_a_ray_checkpoint_resumes_on_the_ray_and_on_the_local_backend(tmp_path, local_ray):
    from cluster.backend import train_ray
    from workers.supervisor import train

    assert train_ray(_config(tmp_path, total_steps=2000), quiet=True) == 0
    run = tmp_path / "run"
    first, _ = load_checkpoint(run)
    assert set(first) == CHECKPOINT_KEYS
    resumed = Config.from_dict({**first["config"], "total_steps": 4000})
    assert train_ray(resumed, resume=str(run), quiet=True) == 0
    second, _ = load_checkpoint(run)
    assert second["counters"]["env_steps"] >= 4000
    assert second["counters"]["updates"] > first["counters"]["updates"]
    step = float(next(iter(second["optimizer"]["state"].values()))["step"])
    assert step == second["counters"]["updates"]  # one Adam step per update, none lost
    local = Config.from_dict({**second["config"], "total_steps": 6000, "backend": "local"})
    assert train(local, resume=str(run), quiet=True) == 0
    third, _ = load_checkpoint(run)
    assert third["counters"]["env_steps"] >= 6000
    assert third["counters"]["updates"] > second["counters"]["updates"]
    steps = sorted(s for s, _ in scalars(run)["charts/SPS"])
    assert steps[-1] >= 6000


def test_pushes_beyond_the_in_flight_bound_are_dropped_and_counted(local_ray):
    from cluster.actors import ParameterServer
    from cluster.seams import RaySeams

    class SlowLearner:
        def pull(self, known):
            return 0, None

        def push(self, batch):
            time.sleep(2.0)
            return True

    cfg = Config(algo="ptf-a3c", task="grid-gprime")
    env = gym.make("ptf/GridWorld-v0")
    ps = ray.remote(num_cpus=0)(ParameterServer).remote(cfg.to_dict(), env.observation_space,
                                                        env.action_space)
    learner = ray.remote(num_cpus=0)(SlowLearner).remote()
    try:
        seams = RaySeams(0, cfg, ps, learner, None, max_inflight=2)
        t0 = time.monotonic()
        assert [seams.push_transitions(("batch", i)) for i in range(5)] == \
            [True, True, False, False, False]
        assert time.monotonic() - t0 < 1.0  # never waits for the learner
        seams.flush()
        counters, _ = ray.get(ps.snapshot.remote())
        assert counters["batches_pushed"] == 5 and counters["batches_dropped"] == 3
    finally:
        ray.kill(learner)
        ray.kill(ps)


# --- a real two-node cluster on this machine ------------------------------------------------
def _free_port() -> int:
    return _free_ports(1)[0]


def _free_ports(n: int) -> list[int]:
    """``n`` distinct free ports: all held open at once, as ports picked one by one can repeat
    (Ray refused a head whose client server and dashboard agent had drawn the same one)."""
    sockets = [socket.socket() for _ in range(n)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def _cluster_pids(temp_dir: str, port: int) -> set[int]:
    """This test's cluster: processes naming its private temp dir or port, and their children."""
    marks = (temp_dir.encode(), f"127.0.0.1:{port}".encode())
    parent, found = {}, set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes()
            parent[int(proc.name)] = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if any(m in cmd for m in marks):
            found.add(int(proc.name))
    grew = True
    while grew:  # the raylets' agents and workers rename themselves (ray::...): take children
        children = {pid for pid, ppid in parent.items() if ppid in found} - found
        found |= children
        grew = bool(children)
    return found


def _stop_cluster(temp_dir: str, port: int) -> None:
    """End exactly this cluster's processes, by pid (``ray stop`` would end every Ray here)."""
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        for pid in _cluster_pids(temp_dir, port):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while _cluster_pids(temp_dir, port) and time.monotonic() < deadline:
            time.sleep(0.2)
    assert not _cluster_pids(temp_dir, port), "the test cluster did not stop"


def _run(cmd, timeout=120, **kw):
    """A command that must succeed; its output in the failure message if it does not."""
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    assert done.returncode == 0, f"{' '.join(cmd)}: exit {done.returncode}\n{done.stderr[-3000:]}"
    return done


def test_a_run_on_a_two_node_cluster_places_workers_on_both_nodes(tmp_path):
    _need_ray()
    ray.shutdown()  # a local instance of the tests above
    ray_cli = str(Path(sys.executable).with_name("ray"))
    port, dashboard, client, agent, node_agent = _free_ports(5)
    # A private, short temp dir (Ray's socket paths must stay short): it marks every process of
    # this cluster, so the test can stop exactly those.
    temp_dir = tempfile.mkdtemp(prefix="rayt", dir="/tmp")
    # Token authentication on every node and on the driver, all with Ray's token file
    # (~/.ray/auth_token, made if missing): given an explicit address, Ray does not turn it on.
    _run([ray_cli, "get-auth-token", "--generate"])
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "token"}
    loopback = {**env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # head and driver: 127.0.0.1
    node_env = {k: v for k, v in env.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    cfg = _config(tmp_path, workers=2, total_steps=3000, ray_address=f"127.0.0.1:{port}")
    driver = ("import json, sys; from a3c_ptf.config import Config; "
              "from cluster.backend import train_ray; "
              "sys.exit(train_ray(Config(**json.loads(sys.argv[1])), quiet=True))")
    try:
        # Free ports where Ray has fixed defaults, so another Ray on this machine does not clash.
        _run([ray_cli, "start", "--head", f"--port={port}", "--num-cpus=2",
              "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp_dir}",
              f"--dashboard-port={dashboard}", f"--ray-client-server-port={client}",
              f"--dashboard-agent-listen-port={agent}"], env=loopback)
        _run([sys.executable, "-m", "cluster.node", "start", f"--address=127.0.0.1:{port}",
              "--num-cpus=2", f"--temp-dir={temp_dir}",
              f"--dashboard-agent-listen-port={node_agent}"], env=node_env, cwd=ROOT)
        # The driver is its own process, as `python launch.py --backend ray` would be.
        _run([sys.executable, "-c", driver, json.dumps(cfg.to_dict())], env=loopback, cwd=ROOT,
             timeout=300)
        info = _actors(tmp_path / "run")
        nodes = info["nodes"]
        assert len(nodes) == 2 and all(n["alive"] and n["address"] == "127.0.0.1"
                                       for n in nodes.values())
        placed = {w["node_id"] for w in info["workers"]}
        assert placed == set(nodes), (placed, nodes)  # one worker on each node
        ckpt, _ = load_checkpoint(tmp_path / "run")
        assert ckpt["counters"]["env_steps"] == sum(w["env_steps"] for w in info["workers"])
        assert ckpt["counters"]["env_steps"] >= 3000
    finally:
        _stop_cluster(temp_dir, port)
        shutil.rmtree(temp_dir, ignore_errors=True)
