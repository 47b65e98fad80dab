"""TorchRL side of the env: a picklable factory for ``GymEnv`` (usable in spawned workers)."""

from __future__ import annotations

import os

from ..worlds import World
from ..registration import GENERIC_ID, WORLD_IDS


def make_gym_env(world: str | os.PathLike | World | list = "straight_corridor", device="cpu", **env_kwargs):
    """A TorchRL ``GymEnv`` of a built-in world, a world file, "random" or a list of worlds
    (one drawn per episode), with categorical actions.

    It is a top-level function, so ``functools.partial(make_gym_env, "circular_corridor")`` can be
    sent to ``ParallelEnv`` or collector workers. ``env_kwargs`` go to
    :class:`~torchrl_explore.envs.CorridorEnv` (``EnvConfig`` fields, ``render_mode`` ...).
    """
    from torchrl.envs import GymEnv

    if isinstance(world, (list, tuple)):
        return GymEnv(GENERIC_ID, world=list(world), categorical_action_encoding=True, device=device, **env_kwargs)
    if isinstance(world, str) and world in WORLD_IDS:
        return GymEnv(WORLD_IDS[world], categorical_action_encoding=True, device=device, **env_kwargs)
    return GymEnv(GENERIC_ID, world=world, categorical_action_encoding=True, device=device, **env_kwargs)
