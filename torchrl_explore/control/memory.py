"""What a policy remembers between frames when it is driven outside a TorchRL env.

Training keeps the memory in the env's transforms (``LastAction``, ``CatFrames``); a policy that
drives one frame at a time (test episodes, ``deploy``) or many side by side (the batched
backend's evaluation) keeps the same numbers here, so that it sees at every step what its
network was trained on.
"""

from __future__ import annotations

import torch

from ..transforms import history_frames, pool_features


class FeatureHistory:
    """The pooled features of the frames ``steps`` steps back, for a batch of robots driving on.

    Like :func:`~torchrl_explore.transforms.make_history_transform` on an env: the first frame
    after :meth:`reset` fills the whole memory (as if the robot had stood there since), and
    each call adds one frame.

    Args:
        steps: the steps back, increasing (``DQNConfig.history``).
    """

    def __init__(self, steps: tuple[int, ...]):
        self.steps = tuple(steps)
        self._span, self._picked = history_frames(self.steps)
        self._frames: torch.Tensor | None = None

    def reset(self) -> None:
        """A new episode: the next frame is the first."""
        self._frames = None

    def __call__(self, features: torch.Tensor) -> torch.Tensor:
        """Add the frames ``features`` (N, 64, 15, 20) and return the history (N, len(steps), 64, 3, 4)."""
        pooled = pool_features(features).unsqueeze(-4)
        if self._frames is None:
            self._frames = pooled.expand(*pooled.shape[:-4], self._span, *pooled.shape[-3:]).clone()
        else:
            self._frames = torch.cat([self._frames[..., 1:, :, :, :], pooled], -4)
        return self._frames[..., self._picked, :, :, :]
