"""Child-process targets for the reliability tests, in a module that imports next to nothing,
so a test that starts several of them does not pay for importing the whole project each time."""


def crash_at_once(metrics, restart=0):
    """What a worker does when its code raises: tell the supervisor, then fail."""
    metrics.put({"kind": "error", "who": "worker 0", "error": "RuntimeError: boom"})
    raise RuntimeError("boom")


def learner_out_of_memory(ctx, restart=0):
    """The real option learner, on a machine where its replay buffer cannot be allocated."""
    import workers.option_learner as option_learner

    def no_memory(self, capacity, obs_dim, *args, **kwargs):
        raise MemoryError(f"Unable to allocate 395. GiB for an array with shape "
                          f"({capacity}, {obs_dim}) and data type float32")

    option_learner.ReplayBuffer.__init__ = no_memory
    option_learner.run_option_learner(ctx, restart)
