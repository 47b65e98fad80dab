"""Every private TorchRL API this package leans on, in one place.

TorchRL does not promise these across releases; each has a test (tests/test_compat.py) that
exercises it against the installed version, so an upgrade that moves one fails here, with its
name, rather than deep inside a training run.
"""

from __future__ import annotations

from torchrl.envs.transforms.transforms import _apply_to_composite as apply_to_composite
from torchrl.envs.transforms.utils import _set_missing_tolerance as set_missing_tolerance

__all__ = [
    "apply_to_composite",
    "collector_carrier",
    "gym_env_of",
    "multistep_window",
    "pool_inboxes",
    "pool_processes",
    "restore_writer_position",
    "sampler_tree_keys",
    "set_missing_tolerance",
    "set_multistep_window",
]

sampler_tree_keys = ("_sum_tree", "_min_tree")
"""The attributes of ``PrioritizedSampler`` that hold its priority trees (in its state dict too)."""


def restore_writer_position(writer, *, cursor: int, write_count: int) -> None:
    """Put a replay buffer's ``RoundRobinWriter`` at ``cursor`` with ``write_count`` writes behind
    it (its state dict has no public constructor)."""
    writer.load_state_dict({"_cursor": cursor, "_write_count": write_count})


def pool_inboxes(pool) -> list:
    """The per-worker input queues of an ``AsyncEnvPool`` (multiprocessing backend), one message each."""
    return list(pool.input_queue)


def pool_processes(pool) -> list:
    """The worker processes of an ``AsyncEnvPool`` (multiprocessing backend)."""
    return list(getattr(pool, "threads", None) or ())


def gym_env_of(env):
    """The gymnasium env (unwrapped) inside a TorchRL ``GymEnv``, possibly transformed."""
    base = getattr(env, "base_env", env)
    return base._env.unwrapped


def collector_carrier(collector):
    """The tensordict a single-process ``Collector`` hands the policy at its next step (the last
    step's next state, reset where an episode ended). Its ``state_dict`` leaves it out (runtime
    env state), so a checkpoint that continues the running episodes saves and refills it."""
    return collector._carrier


def multistep_window(transform):
    """The frames a ``MultiStepTransform`` keeps for the transitions that wait for later rewards
    (batch ``[..., <= n_steps]``), or ``None`` before its first call. It has no state dict."""
    return transform._buffer


def set_multistep_window(transform, window) -> None:
    """Give a ``MultiStepTransform`` the window :func:`multistep_window` read from another."""
    transform._buffer = window
