"""The one place the gymnasium ids are registered (by ``import torchrl_explore``, which stays light:
nothing here imports pybullet or torch).

Spawned worker processes (TorchRL's ``ParallelEnv`` and collectors use the spawn start method)
register the ids as soon as they import the package; ``"torchrl_explore:torchrl_explore/..."``
ids make gymnasium do that import itself.
"""

from __future__ import annotations

import gymnasium as gym

ENTRY_POINT = "torchrl_explore.envs.corridor_env:CorridorEnv"
#: Registered id -> built-in world.
BUILTIN_IDS = {
    "torchrl_explore/StraightCorridor-v0": "straight_corridor",
    "torchrl_explore/CircularCorridor-v0": "circular_corridor",
    "torchrl_explore/ComplexWorld-v0": "complex_world",
    "torchrl_explore/RandomCorridors-v0": "random",  # a new random world every episode
}
GENERIC_ID = "torchrl_explore/Corridor-v0"
#: Built-in world -> registered id.
WORLD_IDS = {world: env_id for env_id, world in BUILTIN_IDS.items()}


def register_envs() -> None:
    """Register every id once; the time limit lives in the env (``max_episode_steps``)."""
    for env_id, world in BUILTIN_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=ENTRY_POINT, kwargs={"world": world})
    if GENERIC_ID not in gym.registry:
        gym.register(GENERIC_ID, entry_point=ENTRY_POINT)
