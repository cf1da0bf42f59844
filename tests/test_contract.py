"""The seams and messages of a3c_ptf/contract.py: both backends' seams fit the protocol, and a
misspelt counter fails loudly instead of counting nothing."""
import inspect
import multiprocessing

import numpy as np
import pytest

from a3c_ptf.call_and_return import transition_batch
from a3c_ptf.contract import (COUNTER_NAMES, TRANSITION_FIELDS, Counter, Kind, Seams,
                              check_counters)
from workers.common import SharedCounters
from workers.seams import LocalSeams

PROTOCOL_MEMBERS = sorted(name for name, value in vars(Seams).items()
                          if inspect.isfunction(value) and not name.startswith("_"))


def _seam_classes():
    classes = [LocalSeams]
    try:
        from cluster.seams import RaySeams
    except ImportError:  # Ray is optional
        return classes
    return classes + [RaySeams]


def _parameters(function):
    return [(p.name, p.kind) for p in inspect.signature(function).parameters.values()]


def test_protocol_lists_what_a_worker_calls():
    assert {"pull_parameters", "push_gradients", "push_transitions", "option_version",
            "pull_option_network", "counter", "add_counters", "send", "should_stop",
            "request_stop"} == set(PROTOCOL_MEMBERS)


@pytest.mark.parametrize("cls", _seam_classes(), ids=lambda c: c.__name__)
def test_seams_satisfy_the_protocol(cls):
    for name in PROTOCOL_MEMBERS:
        assert callable(getattr(cls, name, None)), f"{cls.__name__} lacks {name}"
        assert _parameters(getattr(cls, name)) == _parameters(getattr(Seams, name)), \
            f"{cls.__name__}.{name} has another signature than the protocol's"


def test_counter_names_are_the_constants():
    constants = {v for k, v in vars(Counter).items() if k.isupper()}
    assert constants == set(COUNTER_NAMES) and len(COUNTER_NAMES) == len(constants)
    assert SharedCounters.NAMES == COUNTER_NAMES
    assert {v for k, v in vars(Kind).items() if k.isupper()} == {
        "episode", "losses", "row", "option", "fatal", "error"}


def test_unknown_counter_fails_loudly():
    with pytest.raises(AttributeError):
        Counter.ENV_STEP  # noqa: B018
    with pytest.raises(KeyError, match="env_step"):
        check_counters(["env_step"])
    check_counters(COUNTER_NAMES)
    counters = SharedCounters(multiprocessing.get_context("spawn"))
    with pytest.raises(KeyError):
        counters.get("env_step")
    with pytest.raises(KeyError):
        counters.add(env_step=1)
    assert counters.get(Counter.ENV_STEPS) == 0


def test_ray_seams_refuse_an_unknown_counter():
    cluster_seams = pytest.importorskip("cluster.seams")
    seams = object.__new__(cluster_seams.RaySeams)  # no Ray actors needed to refuse a name
    with pytest.raises(KeyError, match="episode"):
        seams.add_counters(episode=1)


def test_transition_batch_has_the_declared_layout():
    t, d, k = 5, 3, 2
    batch = transition_batch(np.zeros((t, d)), np.zeros(t, np.int64), [0.0] * t,
                             np.zeros((t, d)), np.zeros(t), np.zeros(t), np.ones((t, k)))
    assert len(batch) == len(TRANSITION_FIELDS)
    sizes = {"T": t, "D": d, "K": k}
    for array, (name, dtype, shape) in zip(batch, TRANSITION_FIELDS):
        if dtype is not None:
            assert array.dtype == dtype, name
            assert array.shape == tuple(sizes[s] for s in shape), name
