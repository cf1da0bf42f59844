"""Child-process targets for the reliability tests, in a module that imports next to nothing,
so a test that starts several of them does not pay for importing the whole project each time."""


def crash_at_once(metrics, restart=0):
    """What a worker does when its code raises: tell the supervisor, then fail."""
    metrics.put({"kind": "error", "who": "worker 0", "error": "RuntimeError: boom"})
    raise RuntimeError("boom")
