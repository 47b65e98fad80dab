"""Where the trainer's frames come from: one simulator, N simulator processes, or Ray collectors.

Three layouts, each built from TorchRL's own classes:

- ``workers=1``: one env in this process under a :class:`~torchrl.collectors.Collector` (the
  paper's loop; a checkpoint holds the running episode, so a resumed run is bit for bit).
- ``workers=N``: ``TransformedEnv(ParallelEnv(N, simulator), perception)`` under one
  ``Collector``. Only the pybullet simulators run in the N worker processes; the frozen CNN is
  the outer transform, so it runs once per step on the batch of N frames, here.
- ``ray``: ``Collector(..., backend="ray", num_collectors=N)`` (TorchRL's ``RayCollector``):
  N remote collectors, each with its own env and transform (a remote collector acts on its own
  machine, so the CNN runs there), synchronised so that every batch holds one frame per worker.

A collector batch holds one frame per worker; the trainer consumes them one at a time
(:func:`frames`), so iterations still count environment frames.
"""

from __future__ import annotations

import functools
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from tensordict import TensorDictBase
from torchrl.collectors import BaseCollector, Collector
from torchrl.envs import EnvBase, ParallelEnv

RAY_INSTALL = "pip install 'torchrl_explore[ray]'"


class WorkerError(RuntimeError):
    """A simulator worker or remote collector died or failed; the message says which and how."""


@dataclass(frozen=True)
class Scale:
    """How many simulators step at once, and where.

    Args:
        workers: simulator processes (or Ray collectors); 1 = the single-process loop.
        ray: ``None`` = processes on this machine; ``"local"`` = a Ray cluster started here for
            this run; otherwise the address of a running cluster (``"auto"``, ``"HOST:6379"``).
    """

    workers: int = 1
    ray: str | None = None

    def __post_init__(self):
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"--workers must be a whole number >= 1, got {self.workers!r}")
        if self.ray is not None:
            try:
                import ray  # noqa: F401
            except ImportError as e:
                raise ValueError(f"--ray needs the ray package ({e}); install it with {RAY_INSTALL}") from e

    @property
    def exact_resume(self) -> bool:
        """Whether a checkpoint can hold the running episode (only the in-process env's)."""
        return self.workers == 1 and self.ray is None


def simulators(make_env: Callable[[], EnvBase], workers: int) -> EnvBase:
    """``make_env()`` itself, or ``ParallelEnv`` of ``workers`` copies of it.

    ``use_buffers=False``: the workers send their frames through pipes and the parent blocks on
    them. With shared buffers the parent busy-waits on the workers' done flags, which on this
    2-core machine takes a core from the simulators (measured: 2 workers gave 54 frames/s
    with buffers against 83 without, while other jobs shared the cores).
    """
    return make_env() if workers == 1 else ParallelEnv(workers, make_env, use_buffers=False)


def make_collector(env: EnvBase | None, make_env: Callable[[], EnvBase], policy, scale: Scale, *, seed: int,
                   init_random_frames: int, device) -> BaseCollector:
    """The collector of ``scale``'s layout, yielding one frame per worker per batch.

    Args:
        env: the local env (``simulators`` under the transform) for the process layouts; ``None``
            with Ray, whose collectors build their own.
        make_env: a picklable factory of one simulator with its transform (what a Ray collector
            builds remotely; a top-level function or ``functools.partial``).
        policy: the exploration policy; the trainer calls ``update_policy_weights_`` after updates.
        scale: the layout.
        seed: seeds the remote envs (the local env is seeded by the trainer).
        init_random_frames: random-action frames before the policy acts.
        device: device of the policy and of the collected frames.
    """
    # total_frames=-1: the trainer stops the loop itself, so the collector never closes the env
    # before the final checkpoint has saved its episode.
    common = dict(frames_per_batch=scale.workers, total_frames=-1, device=device,
                  init_random_frames=init_random_frames)
    if scale.ray is None:
        return Collector(env, policy, auto_register_policy_transforms=False, **common)
    ray_init = ({"num_cpus": scale.workers + 1, "include_dashboard": False, "log_to_driver": False}
                if scale.ray == "local" else {"address": scale.ray, "log_to_driver": False})
    collector = Collector(
        make_env, policy, backend="ray", num_collectors=scale.workers, sync=True,
        # torchrl 0.15.0's RayCollector yields nothing for total_frames=-1 (it loops while
        # collected < total), so "endless" is spelled as a count no run reaches.
        **{**common, "total_frames": sys.maxsize},
        backend_options={
            "ray_init_config": ray_init,
            "remote_configs": {"num_cpus": 1, "memory": 1024**3},
            "collector_kwargs": {"auto_register_policy_transforms": False},
        },
    )
    collector.set_seed(seed)
    collector.update_policy_weights_(policy)  # the remote copies start from this policy's weights
    return collector


def frames(collector: BaseCollector, env: EnvBase | None) -> Iterator[tuple[int, TensorDictBase]]:
    """``(worker, frame)`` pairs, in collection order; a frame has batch size ``[1]``.

    The policy's weights are pushed to the workers before each new batch is collected. A dead
    or failing worker becomes one :class:`WorkerError` naming it.
    """
    batches = iter(collector)
    remote = env is None or isinstance(getattr(env, "base_env", env), ParallelEnv)
    while True:
        try:
            data = next(batches)
        except StopIteration:
            return
        except _worker_failures() as e:
            if not remote:  # the in-process env's own error: not a worker's
                raise
            raise WorkerError(_describe_failure(e, env)) from e
        yield from enumerate(data.reshape(-1).split(1))
        collector.update_policy_weights_()


@functools.cache
def _worker_failures() -> tuple[type[BaseException], ...]:
    """What a collector raises when a worker is gone: ParallelEnv's broken pipe, reset
    connection or end of file, or the RuntimeError of its ``close`` naming the dead worker (the
    collector shuts down on the way out); Ray's actor and task errors."""
    failures: tuple[type[BaseException], ...] = (OSError, EOFError, RuntimeError)
    try:
        from ray.exceptions import RayError
    except ImportError:
        return failures
    return (*failures, RayError)


def _describe_failure(error: BaseException, env: EnvBase | None) -> str:
    first_line = (str(error).strip().splitlines() or [""])[0][:200]
    dead = [(i, w) for i, w in enumerate(getattr(getattr(env, "base_env", None), "_workers", None) or ())
            if _exited(w)]
    # the collector has shut down on the way out, terminating the others: name the first to go
    first = [(i, w) for i, w in dead if w.exitcode != -signal.SIGTERM] or dead
    who = ", ".join(f"worker {i} (pid {w.pid}, {_exit(w.exitcode)})" for i, w in first) or "a simulator worker"
    return f"{who} failed: {type(error).__name__}: {first_line}"


def _exited(process) -> bool:
    """Whether a worker process has exited; False for one already closed (then the collector's
    own error, which names it, is the message)."""
    try:
        return not process.is_alive()
    except ValueError:
        return False


def _exit(code: int) -> str:
    return f"killed by signal {-code}" if code < 0 else f"exit code {code}"


__all__ = ["RAY_INSTALL", "Scale", "WorkerError", "frames", "make_collector", "simulators"]
