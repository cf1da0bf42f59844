"""What both backends' drivers share (the local supervisor and the Ray driver): the run folder,
resuming, the sources, the finite checks, checkpoints and policy files, the loop with its policy
snapshots, fatal messages, signals, the restart limit and the exit status (docs/RELIABILITY.md)."""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

import torch

from a3c_ptf.checkpoint import CHECKPOINT_NAME, LoadError, check_fits, save_atomic
from a3c_ptf.config import Config
from a3c_ptf.contract import Counter
from a3c_ptf.networks import build_option_network
from a3c_ptf.sources import (default_source_paths, describe_space, load_source, save_source,
                             space_mismatch)
from workers.common import build_models, domain_of, make_env, obs_dim, resolve_task


def n_options(config: Config, n_sources: int, action_space) -> int:
    """PTF: one option per source; Deep-CAPS: the sources plus the primitive policies."""
    if config.algo == "caps":
        from a3c_ptf.caps import primitive_actions
        return n_sources + len(primitive_actions(action_space))
    return n_sources + int(config.self_option)


def option_names(config: Config, source_paths) -> list[str]:
    """The options' names in the logs: the sources' file stems, then (``--self-option``) "self"."""
    names = [Path(p).stem for p in source_paths]
    return names + ["self"] if config.self_option else names


def failures_in_a_row(before: int, started_at: float, rapid_s: float) -> int:
    """A child's failures in a row: one more if it died within ``rapid_s`` of its start, else 1."""
    return before + 1 if time.monotonic() - started_at < rapid_s else 1


def run_name(config: Config) -> str:
    """CleanRL-style ``{task}__{algo}__{seed}__{time}``."""
    label, _ = resolve_task(config)
    return f"{label.replace('/', '-')}__{config.algo}__{config.seed}__{int(time.time())}"


class RunBase:
    """What every backend's driver shares: talking to the user, resuming, finding the sources,
    the loop and how it ends.

    Needs ``config``, ``quiet``, ``observation_space``, ``action_space``, ``run_dir``, ``board``,
    ``counters`` (``get(name)``), ``fatal``, ``nonfinite``, ``signal_received`` and ``_hurry``,
    ``checkpoint(final)`` and ``save_policy(path)``, and the hooks of :meth:`drive`.
    """

    def say(self, line: str) -> None:
        if not self.quiet:
            print(line, flush=True)

    def _prepare_run(self, checkpoint: dict | None, path, resume: str | None) -> None:
        """Probe the env's spaces, check a resumed checkpoint and the sources, make the folder."""
        config = self.config
        probe = make_env(config)
        self.observation_space, self.action_space = probe.observation_space, probe.action_space
        if checkpoint is not None:
            self._check_spaces(checkpoint, path)
        self.source_paths = self._source_paths(probe)
        probe.close()
        if checkpoint is not None:
            self._check_shapes(checkpoint, path)
        self._check_machine()
        if resume is None:
            config.check_run_folder()
            self.run_dir = Path(config.logdir) / (config.run_name or run_name(config))
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:  # e.g. a name too long, a read-only file system, a file in the way
            raise ValueError(f"cannot create the run folder {self.run_dir} "
                             f"({e.strerror or type(e).__name__}); choose another --logdir or "
                             f"--run-name") from None
        for stale in self.run_dir.glob("*.pt.*.tmp"):  # a save cut short by a kill -9
            stale.unlink(missing_ok=True)
        # Every resolved value (the preset's included), readable without torch.
        tmp = self.run_dir / "config.json.tmp"
        try:
            tmp.write_text(json.dumps(config.to_dict(), indent=1, sort_keys=True) + "\n")
            os.replace(tmp, self.run_dir / "config.json")
        except OSError as e:
            raise ValueError(f"cannot write {self.run_dir / 'config.json'} "
                             f"({e.strerror or type(e).__name__}); free some space or choose "
                             f"another --logdir") from None

    def _check_machine(self) -> None:
        """ValueError if the run does not fit this machine; before any child or folder exists.

        (The local supervisor's; the Ray driver checks the cluster's CPUs once Ray is up.)"""

    def all_finite(self, tensors: dict, env_steps: int, what: str = "parameters") -> bool:
        """False (and a fatal, naming the tensors and the step) if any value is NaN or inf."""
        bad = [k for k, v in tensors.items()
               if isinstance(v, torch.Tensor) and v.is_floating_point()
               and not bool(torch.isfinite(v).all())]
        if not bad:
            return True
        self.nonfinite = True
        self.fatal = self.fatal or (
            f"non-finite values (NaN or inf) in the {what} "
            f"{', '.join(bad[:4])}{' …' if len(bad) > 4 else ''} at env step "
            f"{env_steps:,}; the checkpoint on disk was not overwritten")
        return False

    @staticmethod
    def load_state(checkpoint: dict, path, actor, critic, optimizer, load_counters, net) -> None:
        """Copy a checkpoint into the fresh models; any misfit is one line (a LoadError)."""
        try:
            actor.load_state_dict(checkpoint["actor"])
            critic.load_state_dict(checkpoint["critic"])
            optimizer.load_state_dict(checkpoint["optimizer"])
            load_counters(checkpoint["counters"])
            if net is not None and checkpoint.get("option_network"):
                net.load_state_dict(checkpoint["option_network"])
        except Exception as e:  # noqa: BLE001  (a damaged file can trip any of them: one line)
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise LoadError(f"{path}: does not fit this run's networks ({type(e).__name__}: "
                            f"{first})") from None

    def finite_state(self, actor: dict, critic: dict, optimizer: dict, env_steps: int,
                     option_network: dict | None = None, what: str = "parameters") -> bool:
        """:meth:`all_finite` over every parameter and Adam moment of a checkpoint's parts."""
        parts = {"actor": actor, "critic": critic, "option_network": option_network or {}}
        tensors = {f"{part}.{k}": v for part, d in parts.items() for k, v in d.items()}
        for i, st in optimizer["state"].items():
            tensors.update({f"optimizer.state.{i}.{k}": v for k, v in st.items()})
        return self.all_finite(tensors, env_steps, what)

    def write_checkpoint(self, actor: dict, critic: dict, optimizer: dict, counters: dict,
                         option_network: dict | None, what: str = "parameters") -> Path | None:
        """The checkpoint both drivers write (atomically, the last one kept as ``.prev``) and
        ``policy.pt`` beside it; nothing is written if any value is NaN or inf (returns None)."""
        state = {
            "format": "a3c_ptf.checkpoint/1",
            "config": self.config.to_dict(),
            "actor": actor, "critic": critic, "optimizer": optimizer, "counters": counters,
            "source_paths": [str(p) for p in self.source_paths],
            "observation_space": describe_space(self.observation_space),
            "action_space": describe_space(self.action_space),
            "saved_at": datetime.now().isoformat(timespec="seconds"),
        }
        if option_network is not None:
            state["option_network"] = option_network
        if not self.finite_state(actor, critic, optimizer, counters[Counter.ENV_STEPS],
                                 option_network, what):
            return None
        path = save_atomic(state, self.run_dir / CHECKPOINT_NAME, keep_previous=True)
        self.save_policy(self.run_dir / "policy.pt")
        return path

    def save_actor(self, path: Path, actor, env_steps: int) -> Path:
        """``actor`` as a source-policy file (docs/SOURCES.md), labelled with this run's task."""
        label, task = resolve_task(self.config)
        return save_source(path, actor, self.observation_space, self.action_space,
                           task=task or label,
                           hidden=(self.config.hidden,) * self.config.hidden_layers,
                           activation=self.config.activation, env_steps=int(env_steps))

    def exit_status(self) -> int:
        """Say how the run ended; 1 after a fatal error, 128 + signal after a signal, else 0."""
        if self.fatal:
            where = (f"the last good checkpoint is in {self.run_dir}"
                     if (self.run_dir / CHECKPOINT_NAME).exists() else "no checkpoint was written")
            print(f"error: {self.fatal}; {where}", file=sys.stderr, flush=True)
            return 1
        if self.signal_received is not None:
            self.say(f"stopped by {signal.Signals(self.signal_received).name}; "
                     f"checkpoint in {self.run_dir}")
            return 128 + self.signal_received
        return 0

    def _check_spaces(self, checkpoint: dict, path: Path) -> None:
        """A checkpoint only resumes on an env with the spaces it was trained on."""
        for what, space in (("observation", self.observation_space),
                            ("action", self.action_space)):
            desc = checkpoint.get(f"{what}_space")
            why = desc and space_mismatch(desc, space)
            if why:
                raise LoadError(f"{path}: its {what} space does not match the env of this run "
                                f"({why})")

    def _check_shapes(self, checkpoint: dict, path: Path) -> None:
        """The checkpoint's tensors against this run's networks, built on the meta device: a
        file (or a flag) declaring a huge network is one line, not a huge allocation."""
        n_in = obs_dim(self.observation_space)
        parts = [("actor", lambda: build_models(self.config, self.observation_space,
                                                self.action_space)[0]),
                 ("critic", lambda: build_models(self.config, self.observation_space,
                                                 self.action_space)[1])]
        if self.config.uses_options and checkpoint.get("option_network"):
            n_opt = n_options(self.config, len(self.source_paths), self.action_space)
            parts.append(("option_network",
                          lambda: build_option_network(self.config, n_in, n_opt)))
        for what, make in parts:
            check_fits(make, checkpoint[what], path, what)

    def _source_paths(self, env) -> list[Path]:
        if not self.config.uses_options:
            return []
        if self.config.sources:
            paths = [Path(p) for p in self.config.sources]
        else:
            domain = domain_of(self.config)
            if domain is None:
                raise ValueError(f"--algo {self.config.algo} on a plain Gymnasium env needs "
                                 f"--sources FILE [FILE ...]")
            paths = default_source_paths(domain)
        for p in paths:
            load_source(p, env)  # fails early, with one line, on a missing or unfit file
        return paths

    # --- the loop, both backends ----------------------------------------------------------
    def drive(self) -> None:
        """Until the budget is spent, a fatal error or a stop: take in what the run sent, write
        the policy snapshots that are due (every ``--policy-snapshot-every`` env steps), restart
        what died, and checkpoint every ``--checkpoint-every`` seconds."""
        last_checkpoint = time.monotonic()
        every = self.config.policy_snapshot_every
        steps = self.counters.get(Counter.ENV_STEPS)
        next_snapshot = (steps // every + 1) * every if every else None
        while True:
            self._take_in()
            # Read before the snapshots: the steps that end the run are then the snapshots' too.
            done = self.fatal or self._stopped() or self.config.budget_spent(self.counters.get)
            if next_snapshot is not None and not self.fatal:
                next_snapshot = self._write_due_snapshots(next_snapshot, every)
            if done or self.fatal:
                break
            self._restart_dead()
            if time.monotonic() - last_checkpoint >= self.config.checkpoint_every:
                self._periodic(self.checkpoint)
                last_checkpoint = time.monotonic()
            self._pause()

    def _write_due_snapshots(self, next_snapshot: int, every: int) -> int:
        """Every snapshot due by now, the first not yet due returned. Where this loop fell
        behind (a busy machine) several are due at once: each gets the policy of now, its file
        the env steps of now."""
        while self.counters.get(Counter.ENV_STEPS) >= next_snapshot and self._can_snapshot():
            if not self._snapshot_is_finite():  # a fatal now: the run ends
                return next_snapshot + every
            self._periodic(self.save_policy,
                           self.run_dir / "snapshots" / f"policy_{next_snapshot}.pt")
            next_snapshot += every
        return next_snapshot

    def _take_in(self) -> None:
        """The children's messages (and, where the backend learns of them so, their ends)."""
        raise NotImplementedError

    def _can_snapshot(self) -> bool:
        """Whether the global actor can be read now (a snapshot that cannot waits its turn)."""
        return True

    def _snapshot_is_finite(self) -> bool:
        """The global actor as a snapshot would write it has no NaN or inf (else a fatal)."""
        raise NotImplementedError

    def _stopped(self) -> bool:
        """A stop was asked for (a signal, a child, the backend)."""
        raise NotImplementedError

    def _restart_dead(self) -> None:
        """Restart the children that died (a backend that does so as it learns of it: nothing)."""

    def _periodic(self, write, *args) -> None:
        """A periodic write: a snapshot, a checkpoint."""
        write(*args)

    def _pause(self) -> None:
        """Between two turns of the loop (a backend whose :meth:`_take_in` waits: nothing)."""

    def _on_fatal(self, msg: dict) -> None:
        """A child's fatal message ends the run; a non-finite one keeps the checkpoint on disk."""
        self.fatal = self.fatal or f"{msg['who']}: {msg['error']}"
        self.nonfinite = self.nonfinite or "non-finite" in str(msg.get("error"))

    def _on_signal(self, signum, _frame) -> None:
        """SIGINT / SIGTERM: the first stops the run (exit 128 + signal, docs/RELIABILITY.md)."""
        if self.signal_received is None:
            self.signal_received = signum
            self._ask_to_stop()
        else:  # a second Ctrl-C: stop waiting for the children (they are killed), still save
            self._hurry = True

    def _ask_to_stop(self) -> None:
        """Tell the children to stop, on the first signal (a backend that asks at shut-down:
        nothing)."""

    def _restart_allowed(self, name: str, failures: int, why: str, limit: int, rapid_s: float,
                         died: str = "died") -> bool:
        """False, and a fatal error, once ``name`` has failed more than ``limit`` times in a row
        within ``rapid_s`` of its start (it would only loop); else its restart is counted."""
        if failures > limit:
            self.fatal = (f"{name} {died} {failures} times in a row within {rapid_s:.0f} s of its "
                          f"start ({why}); stopping the run")
            return False
        self.board.count_restart(name)
        return True

    def _final_checkpoint(self) -> None:
        """The checkpoint at the end, unless the run went non-finite (the last good one stays)."""
        if self.nonfinite:
            return
        try:
            self.checkpoint(final=True)
        except Exception as e:  # e.g. a full disk: say so, and exit non-zero
            self.fatal = self.fatal or f"the final checkpoint failed ({type(e).__name__}: {e})"
