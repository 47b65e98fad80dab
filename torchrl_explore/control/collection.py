"""Where the trainer's frames come from: one simulator, N simulator processes, or Ray collectors.

Three layouts, each built on TorchRL's own classes:

- ``workers=1``: one env in this process under a :class:`~torchrl.collectors.Collector` (the
  paper's loop; a checkpoint holds the running episode, so a resumed run is bit for bit); with
  the batched backend, that env steps ``envs`` robots at once (their episodes checkpointed alike).
- ``workers=N``: :class:`PoolCollector`: N processes of ``envs_per_worker`` pybullet simulators
  each (TorchRL's :class:`~torchrl.envs.AsyncEnvPool`, shared-memory exchange). Only the
  simulators run there; the frozen CNN and the policy run here, batched over whichever frames
  are ready, while the workers step their other simulators. No barrier: a worker never waits
  for the slowest one, and this process never waits for a whole batch.
- ``ray``: ``Collector(..., backend="ray", num_collectors=N)`` (TorchRL's ``RayCollector``):
  N remote collectors, each with its own env and transform (a remote collector acts on its own
  machine, so the CNN runs there), synchronised so that every batch holds one frame per worker.

The trainer consumes the frames one at a time (:func:`iter_frames`), so iterations still count
environment frames, one gradient step each, whatever the layout.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import BaseCollector, Collector
from torchrl.envs import AsyncEnvPool, EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..checks import is_number, is_whole
from ..compat import pool_inboxes, pool_processes

RAY_INSTALL = "pip install 'torchrl_explore[ray]'"
BACKENDS = ("pybullet", "batched")


class WorkerError(RuntimeError):
    """A simulator worker or remote collector died or failed; the message says which and how."""


@dataclass(frozen=True)
class Scale:
    """How many simulators step at once, and where.

    Args:
        workers: simulator processes (or Ray collectors); 1 = the single-process loop.
        ray: ``None`` = processes on this machine; ``"local"`` = a Ray cluster started here for
            this run; otherwise the address of a running cluster (``"auto"``, ``"HOST:6379"``).
        envs_per_worker: simulators in each worker process (not with Ray). A worker steps one
            while the others wait for their actions, so it is never idle (README, Scale).
        backend: "pybullet" (the reference simulator) or "batched" (:class:`~torchrl_explore.batched.BatchedCorridorEnv`:
            ``envs`` robots stepped at once in torch, in this process, on the run's device).
        envs: robots of the batched backend; every collector step is one frame of each.
        updates_per_batch: gradient steps per collector step of the batched backend (the
            pybullet layouts make one per frame).
        random_pool: random worlds the batched backend draws from for ``"random"`` (made when
            the env is built; the pybullet env makes a new one per episode instead).
        hard_worlds: share of the batched backend's pool episodes that start in a pool world
            whose last episode crashed (or not yet visited); 0 draws them uniformly.
    """

    workers: int = 1
    ray: str | None = None
    envs_per_worker: int = 4
    backend: str = "pybullet"
    envs: int = 1
    updates_per_batch: int = 1
    random_pool: int = 64
    hard_worlds: float = 0.0

    def __post_init__(self):
        for name in ("workers", "envs_per_worker", "envs", "updates_per_batch", "random_pool"):
            value = getattr(self, name)
            if not is_whole(value) or value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be a whole number >= 1, got {value!r}")
        if not is_number(self.hard_worlds) or not 0 <= self.hard_worlds <= 1:
            raise ValueError(f"--hard-worlds is a share of episodes, from 0 to 1; got {self.hard_worlds!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "batched" and (self.workers > 1 or self.ray is not None):
            raise ValueError("--backend batched steps all its robots in this process: use --envs N, not --workers or --ray")
        if self.backend == "pybullet" and (self.envs > 1 or self.updates_per_batch > 1
                                           or self.random_pool != Scale.random_pool or self.hard_worlds):
            raise ValueError("--envs, --updates-per-batch, --random-pool and --hard-worlds go with --backend batched; pybullet "
                             "simulators scale with --workers (and draw a new random world every episode)")
        if self.ray is not None:
            try:
                import ray  # noqa: F401
            except ImportError as e:
                raise ValueError(f"--ray needs the ray package ({e}); install it with {RAY_INSTALL}") from e

    @property
    def in_process(self) -> bool:
        """Whether the simulators run in this process (one pybullet env, or the batched backend)."""
        return self.workers == 1 and self.ray is None

    @property
    def simulators(self) -> int:
        """Simulators stepping at once: one episode tracker each."""
        if self.backend == "batched":
            return self.envs
        return self.workers * (self.envs_per_worker if self.ray is None and self.workers > 1 else 1)

    @property
    def updates_per_step(self) -> int:
        """Gradient steps per item of :func:`iter_frames` (a frame, or a batched backend's batch)."""
        return self.updates_per_batch if self.backend == "batched" else 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class PoolCollector:
    """Frames from ``workers`` processes of ``envs_per_worker`` simulators each, acted on here.

    The workers are TorchRL's :class:`~torchrl.envs.AsyncEnvPool` (multiprocessing, shared-memory
    exchange, ``step_and_maybe_reset``). Each round takes the results of whichever simulators
    have finished their step, applies ``transform`` (the frozen CNN) once to their next frames,
    batched, picks their next actions with ``policy`` and sends them back. A finished episode's
    reset frame is the only frame transformed outside the step that produced it.

    Written here rather than taken from TorchRL's ``AsyncBatchedCollector``, which does the
    same with a policy server: its server sees only the frames it acts on, so the replay's
    next-frame features would cost a second CNN pass per frame, and its coordinator threads
    cost this process more per frame than this loop (README, Scale).

    Frames arrive in the order the simulators finish, so a run with workers is not repeatable
    bit for bit (each simulator's episodes are: they are seeded).

    Args:
        make_simulator: a picklable factory of one simulator (TorchRL env with a ``depth`` frame).
        transform: what turns a frame into the policy's input (applied as a module).
        policy: the exploration policy (the trainer's own module: its weights are always current).
        scale: the layout.
        seed: seeds the simulators (each its own seed drawn from it).
        init_random_frames: frames with uniformly random actions before the policy acts.
        device: where the frames go (the policy's device).
    """

    def __init__(self, make_simulator: Callable[[], EnvBase], transform, policy, scale: Scale, *, seed: int,
                 init_random_frames: int, device):
        n = scale.simulators
        seeds = np.random.SeedSequence(seed).generate_state(n).tolist()
        self.pool = AsyncEnvPool([functools.partial(_seeded, make_simulator, s) for s in seeds],
                                 backend="multiprocessing", exchange="shm", envs_per_worker=scale.envs_per_worker)
        self.transform, self.policy, self.device = transform, policy, device
        self.random_frames = init_random_frames
        self._raw_keys = [*self.pool.full_observation_spec.keys(True, True), *self.pool.full_done_spec.keys(True, True)]
        self._reward_keys = list(self.pool.full_reward_spec.keys(True, True))
        self._action_spec = self.pool.full_action_spec_unbatched
        self._traj_ids = torch.arange(n)

    @property
    def processes(self) -> list:
        """The worker processes (to name the one that died)."""
        return pool_processes(self.pool)

    def __iter__(self) -> Iterator[TensorDictBase]:
        """Batches of transitions (features, action, next features, reward, done flags, the
        simulator's ``env_index``), one per round, as many frames as simulators were ready."""
        pool, n = self.pool, self.pool.num_envs
        pool.async_reset_send(env_index=list(range(n)))
        reset = self._received(pool.async_reset_recv, min_get=n)
        root = self._observe(reset.select(*self._raw_keys)).set("env_index", _env_index(reset))
        frames = 0
        while True:
            self._send(self._act(root, frames))
            data, reset = self._received(pool.async_step_and_maybe_reset_recv, min_get=1)
            data = data.to(self.device)
            self._observe(data.get("next"))
            env_index = _env_index(data)
            data.set(("collector", "traj_ids"), self._traj_ids[env_index])
            # the next round acts on the next frames, or on the reset frames where an episode ended
            root = data.get("next").exclude(*self._reward_keys).clone().set("env_index", env_index)
            done = data.get(("next", "done")).reshape(-1)
            if done.any():
                root[done] = self._observe(reset[done].select(*self._raw_keys).to(self.device))
                self._traj_ids[env_index[done]] = self._traj_ids.max() + 1 + torch.arange(int(done.sum()))
            frames += data.numel()
            yield data

    def _send(self, acted: TensorDictBase) -> None:
        """Send the actions once every worker's inbox (the pool's one-message input queue) has
        room: the send puts at most one message in each, so it cannot block, and a worker that
        died with a message unread is reported instead of blocking the run for ever."""
        for inbox in pool_inboxes(self.pool):
            while inbox.full():
                self._raise_if_a_worker_died()
                time.sleep(1e-4)
        self._raise_if_a_worker_died()
        self.pool.async_step_and_maybe_reset_send(acted)

    def _raise_if_a_worker_died(self) -> None:
        dead = _dead_workers(self.processes)
        if dead:
            raise WorkerError(f"{dead} failed: its process exited")

    def _received(self, receive, **kwargs):
        """``receive(**kwargs)``; the pool's error for a dead or failing simulator (a
        RuntimeError, found within 0.1 s even while the other workers' frames keep coming)
        becomes one :class:`WorkerError` naming the worker."""
        try:
            return receive(**kwargs)
        except (RuntimeError, OSError, EOFError) as e:
            raise WorkerError(_describe_failure(e, self.processes)) from e

    def _observe(self, data: TensorDictBase) -> TensorDictBase:
        """``data`` with its raw frames replaced by the policy's input (the CNN's features)."""
        with torch.no_grad():
            return self.transform(data)

    def _act(self, root: TensorDictBase, frames: int) -> TensorDictBase:
        """The policy's actions, or random ones for the first frames. The policy runs either way:
        the pool stacks the results of several simulators, and they must hold the same keys."""
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            acted = self.policy(root)
        if frames < self.random_frames:
            acted.set("action", self._action_spec.rand(root.shape)["action"].to(root.device))
        return acted

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """Nothing to send: the policy acts in this process with the learner's own weights."""

    def shutdown(self) -> None:
        self.pool.shutdown()


def _env_index(data: TensorDictBase) -> torch.Tensor:
    """The pool's ``env_index`` entry as a tensor (it comes as a tensor or a non-tensor stack)."""
    index = data.get("env_index")
    return index if isinstance(index, torch.Tensor) else torch.tensor(index.tolist())


def _seeded(make_simulator: Callable[[], EnvBase], seed: int) -> EnvBase:
    """``make_simulator()`` seeded (runs in the worker; AsyncEnvPool itself has no set_seed)."""
    env = make_simulator()
    env.set_seed(seed)
    return env


def simulator_seed(seed: int, iteration: int) -> int:
    """The training simulators' seed: the run's, plus the iterations done. The in-process
    layouts' checkpoints hold the running episodes; where a resumed run's are not restored (with
    workers or Ray, or another number of robots) it starts new ones, seeded by where it stands,
    so that they are not the first run's again."""
    return seed + iteration


def make_collector(make_env, policy, scale: Scale, *, env: EnvBase | None, seed: int, init_random_frames: int,
                   device) -> BaseCollector | PoolCollector:
    """The collector of ``scale``'s layout.

    Args:
        make_env: a picklable factory of one simulator with its transform (what a Ray collector
            builds remotely), with ``simulator()`` and ``transform()`` for the worker layout.
        policy: the exploration policy; the trainer calls ``update_policy_weights_`` after updates.
        scale: the layout.
        env: the in-process env (``make_env()``, already seeded) of the single-process layout.
        seed: seeds the simulators of the other layouts, and the batched backend's robots.
        init_random_frames: random-action frames before the policy acts.
        device: device of the policy and of the collected frames.
    """
    if scale.ray is None and scale.workers > 1:
        return PoolCollector(make_env.simulator, make_env.transform(), policy, scale, seed=seed,
                             init_random_frames=init_random_frames, device=device)
    # total_frames=-1: the trainer stops the loop itself, so the collector never closes the env
    # before the final checkpoint has saved its episode.
    common = dict(frames_per_batch=scale.envs if scale.backend == "batched" else scale.workers, total_frames=-1,
                  device=device, init_random_frames=init_random_frames)
    if scale.ray is None:
        # The batched env's seed only reseeds its generator (a restored checkpoint's replaces it at
        # the collector's first reset); the pybullet env's was seeded by the recipe, and seeding it
        # again would reset it, ending the episode a checkpoint restores.
        if scale.backend == "batched":
            env.set_seed(seed)
        # The trainer copies what it keeps of each batch into the replay buffer, so the collector
        # may hand out the same tensordict every time, and no trajectory ids (the loss reads none).
        return Collector(env, policy, auto_register_policy_transforms=False, return_same_td=True,
                         track_traj_ids=False, trust_policy=True, **common)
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


def iter_frames(collector: BaseCollector | PoolCollector, scale: Scale) -> Iterator[tuple[list[int], TensorDictBase]]:
    """``(simulators, transitions)`` in collection order: with the pybullet layouts one frame at a
    time (batch size ``[1]``, so that each gets its gradient step), with the batched backend one
    frame of every robot (batch size ``[envs]``).

    With Ray the policy's weights are pushed to the remote copies before each new batch is
    collected; the other layouts act with the learner's own module, so there is nothing to send.
    A dead or failing worker becomes one :class:`WorkerError` naming it (a Ray collector by its
    index, actor, process and node: a lost machine is named).
    """
    batches = iter(collector)
    while True:
        try:
            data = next(batches)
        except StopIteration:
            return
        except _ray_failures() as e:
            raise WorkerError(_describe_ray_failure(e, collector)) from e
        data = data.reshape(-1)
        simulators = data.pop("env_index").tolist() if "env_index" in data.keys() else list(range(data.numel()))
        if scale.backend == "batched" or data.numel() == 1:
            yield simulators, data
        else:
            yield from (([sim], frame) for sim, frame in zip(simulators, data.split(1)))
        if scale.ray is not None:
            try:
                collector.update_policy_weights_()
            except _ray_failures() as e:
                raise WorkerError(_describe_ray_failure(e, collector)) from e


@functools.cache
def _ray_failures() -> tuple[type[BaseException], ...]:
    """What a Ray collector raises when a remote worker is gone (nothing without ray)."""
    try:
        from ray.exceptions import RayError
    except ImportError:
        return ()
    return (RayError,)


def _describe_ray_failure(error: BaseException, collector) -> str:
    """E.g. "Ray collector 1 (actor 6dde..., pid 4242, node 140e... at 10.0.0.7: its node died) failed:
    ActorDiedError". The collector is found by the error's actor id among the remote collectors;
    the pid, node and IP are read from Ray's own message, which names them but has no fields
    for them."""
    text = str(error)
    actor = getattr(error, "actor_id", None)
    ids = [handle._actor_id.hex() for handle in getattr(collector, "remote_collectors", ())]  # Ray actor handles
    who = f"Ray collector {ids.index(actor)}" if actor in ids else "a Ray collector"
    facts = [f"actor {actor}"] if actor else []
    if pid := re.search(r"\bpid: (\d+)", text):
        facts.append(f"pid {pid[1]}")
    if node := re.search(r"Node Id: ([0-9a-f]+)", text):
        ip = re.search(r"\bip: (\S+)", text)
        facts.append(f"node {node[1]}" + (f" at {ip[1]}" if ip else "") + (": its node died" if "node has died" in text else ""))
    if facts:
        who += f" ({', '.join(facts)})"
    first_line = (text.strip().splitlines() or [""])[0][:200]
    return f"{who} failed: {type(error).__name__}: {first_line}"


def _describe_failure(error: BaseException, processes) -> str:
    first_line = (str(error).strip().splitlines() or [""])[0][:200]
    return f"{_dead_workers(processes) or 'a simulator worker'} failed: {type(error).__name__}: {first_line}"


def _dead_workers(processes) -> str:
    """The exited workers, e.g. "worker 1 (pid 4242, killed by signal 9)"; "" when none has.
    The others may have been terminated on the way out: the first to go is named."""
    dead = [(i, w) for i, w in enumerate(processes) if _exited(w)]
    first = [(i, w) for i, w in dead if w.exitcode != -signal.SIGTERM] or dead
    return ", ".join(f"worker {i} (pid {w.pid}, {_exit(w.exitcode)})" for i, w in first)


def _exited(process) -> bool:
    """Whether a worker process has exited; False for one already closed (then the collector's
    own error, which names it, is the message)."""
    try:
        return not process.is_alive()
    except ValueError:
        return False


def _exit(code: int) -> str:
    return f"killed by signal {-code}" if code < 0 else f"exit code {code}"


__all__ = ["RAY_INSTALL", "PoolCollector", "Scale", "WorkerError", "iter_frames", "make_collector", "simulator_seed"]
