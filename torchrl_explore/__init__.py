"""torchrl_explore: CNN-based deep RL exploration of corridors from depth images (Tai & Liu 2016).

Importing the package registers the gymnasium ids ``torchrl_explore/StraightCorridor-v0``,
``torchrl_explore/CircularCorridor-v0``, ``torchrl_explore/ComplexWorld-v0`` and
``torchrl_explore/Corridor-v0`` (any world file: ``world=PATH``).
"""

from .registration import register_envs

__version__ = "0.1.0"

register_envs()
