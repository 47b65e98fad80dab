"""The batched backend: N corridor worlds per step in torch tensors (CPU or CUDA).

A second simulator beside the pybullet one (``sim/``), with the same observations, rules and
episode ends, built for volume: :class:`BatchedCorridorEnv` is a TorchRL ``EnvBase`` with
``batch_size=[N]``. Its depth frames, motion and contacts are checked against pybullet's by the
tests, not assumed.
"""

from .env import CAUSES, BatchedCorridorEnv
from .pack import PackError, PackedWorlds, pack_worlds
from .render import DepthRaycaster

__all__ = ["CAUSES", "BatchedCorridorEnv", "DepthRaycaster", "PackError", "PackedWorlds", "pack_worlds"]
