"""The gymnasium env, its registration and TorchRL factories."""

from ..commands import FORWARD, LEFT, RIGHT
from .corridor_env import REACHED_END, CorridorEnv, EnvConfig
from ..registration import BUILTIN_IDS, GENERIC_ID, WORLD_IDS, register_envs
from .torchrl_env import make_gym_env

__all__ = [
    "BUILTIN_IDS", "FORWARD", "GENERIC_ID", "LEFT", "REACHED_END", "RIGHT", "WORLD_IDS", "CorridorEnv", "EnvConfig",
    "make_gym_env", "register_envs",
]
