"""The perception CNN of Tai & Liu 2016 (Fig. 1) and the depth preprocessing it was trained with.

A 120 x 160 depth frame goes through three stages of convolution -> 2x2 max-pool -> ReLU; the
last ReLU's maps (64 x 15 x 20) are the DQN's state, and a fully connected layer maps them to
logits over the three commands. The config travels in every checkpoint so that a frozen network
is always fed the same preprocessing it was trained on.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from ..commands import COMMANDS

INVALID_POLICIES = ("zero", "max_range")
"""What a pixel without a reading (NaN, inf, 0 or negative) becomes; see ``PerceptionConfig.invalid``."""


@dataclass(frozen=True)
class PerceptionConfig:
    """Architecture and input preprocessing of the perception CNN; saved in every checkpoint."""

    height: int = 120
    """Rows of the depth frame (the paper's 160 x 120 input)."""
    width: int = 160
    """Columns of the depth frame."""
    channels: tuple[int, ...] = (32, 32, 64)
    """Filters of each conv stage. The first 32 (the authors' earlier obstacle-avoidance net), the
    last 64 (Fig. 1); the middle one is not given in the paper and is kept at 32 so that one
    forward pass costs ~80 MMAC and the CNN keeps up with the simulator on a laptop CPU."""
    kernel_sizes: tuple[int, ...] = (5, 3, 3)
    """Square kernel of each conv stage, odd, with 'same' padding. 5x5 first as in the earlier
    paper; 3x3 after the first pooling (not given in the paper)."""
    dropout: float = 0.5
    """Dropout on the feature maps before the fully connected layer, training only; the frozen
    features never see it."""
    max_range: float = 4.5
    """Depth in metres that maps to 1.0; farther readings are clamped (Kinect v1 useful range)."""
    invalid: str = "zero"
    """Value of a pixel without a reading: ``"zero"`` (0.0, a value no valid reading takes once
    the robot keeps 0.6 m from walls, so the CNN can learn to ignore holes; the augmentation
    teaches it) or ``"max_range"`` (1.0, i.e. "nothing seen": a Kinect reports 0 beyond range)."""

    def __post_init__(self):
        # Normalise lists (JSON, checkpoints) to tuples so equality and hashing work.
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "kernel_sizes", tuple(int(k) for k in self.kernel_sizes))
        if not self.channels or len(self.channels) != len(self.kernel_sizes):
            raise ValueError(
                f"channels {self.channels} and kernel_sizes {self.kernel_sizes} must be non-empty "
                "and of the same length (one per conv stage)"
            )
        if any(c < 1 for c in self.channels):
            raise ValueError(f"channels must be positive, got {self.channels}")
        if any(k < 1 or k % 2 == 0 for k in self.kernel_sizes):
            raise ValueError(f"kernel_sizes must be odd ('same' padding), got {self.kernel_sizes}")
        scale = 2 ** len(self.channels)
        if self.height % scale or self.width % scale:
            raise ValueError(
                f"frame {self.height}x{self.width} is not divisible by 2**{len(self.channels)} "
                f"= {scale} (one 2x2 pooling per stage)"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not self.max_range > 0:
            raise ValueError(f"max_range must be > 0 metres, got {self.max_range}")
        if self.invalid not in INVALID_POLICIES:
            raise ValueError(f"invalid must be one of {INVALID_POLICIES}, got {self.invalid!r}")

    @property
    def frame_shape(self) -> tuple[int, int]:
        """(height, width) of the raw depth frame."""
        return self.height, self.width

    @property
    def feature_shape(self) -> tuple[int, int, int]:
        """(channels, rows, columns) of the last ReLU maps: (64, 15, 20) by default."""
        scale = 2 ** len(self.channels)
        return self.channels[-1], self.height // scale, self.width // scale

    def to_dict(self) -> dict:
        """Plain types only (lists, not tuples), so ``torch.load(weights_only=True)`` reads it."""
        d = asdict(self)
        d["channels"] = list(self.channels)
        d["kernel_sizes"] = list(self.kernel_sizes)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PerceptionConfig:
        """Inverse of :meth:`to_dict`; unknown or missing keys raise ``ValueError`` naming them."""
        names = {f.name for f in fields(cls)}
        unknown, missing = sorted(set(d) - names), sorted(names - set(d))
        if unknown or missing:
            raise ValueError(f"perception config: unknown keys {unknown}, missing keys {missing}")
        return cls(**d)


def has_reading(depth: torch.Tensor) -> torch.Tensor:
    """Where a depth frame (metres) has a reading: a hole is 0 (as OpenNI / Kinect raw and the
    Kinect noise model report one) or NaN, and every consumer of frames must read both alike."""
    return torch.isfinite(depth) & (depth > 0)


def preprocess_depth(depth: torch.Tensor, config: PerceptionConfig) -> torch.Tensor:
    """Metric depth frames ``(..., H, W)`` -> CNN input ``(..., 1, H, W)`` float32 in [0, 1].

    Pixels without a reading (NaN, +-inf, 0 or negative: a Kinect reports 0, a simulator or a
    ``32FC1`` bag may give NaN) become the config's ``invalid`` value; valid ones are clamped to
    ``[0, max_range]`` and divided by ``max_range``.

    Args:
        depth: depth in metres; any leading batch dimensions.
        config: supplies ``frame_shape``, ``max_range`` and ``invalid``.

    Raises:
        ValueError: if the trailing dimensions are not ``config.frame_shape``.
    """
    if tuple(depth.shape[-2:]) != config.frame_shape or depth.dim() < 2:
        raise ValueError(
            f"depth frames must have shape (..., {config.height}, {config.width}), "
            f"got {tuple(depth.shape)}"
        )
    depth = depth.to(torch.float32)
    invalid = ~has_reading(depth)
    fill = 0.0 if config.invalid == "zero" else config.max_range
    depth = torch.where(invalid, fill, depth).clamp_(0.0, config.max_range) / config.max_range
    return depth.unsqueeze(-3)


class PerceptionNet(nn.Module):
    """Depth CNN: ``features`` are the DQN state, ``forward`` gives command logits.

    Args:
        config: architecture and preprocessing; the default is the paper's network.

    Examples:
        >>> net = PerceptionNet()
        >>> x = preprocess_depth(torch.full((2, 120, 160), 3.0), net.config)
        >>> net.features(x).shape, net(x).shape
        (torch.Size([2, 64, 15, 20]), torch.Size([2, 3]))
    """

    def __init__(self, config: PerceptionConfig = PerceptionConfig()):
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        in_channels = 1
        for out_channels, k in zip(config.channels, config.kernel_sizes):
            layers += [
                nn.Conv2d(in_channels, out_channels, k, padding=k // 2),
                nn.MaxPool2d(2),
                nn.ReLU(),
            ]
            in_channels = out_channels
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Dropout(config.dropout),
            nn.Linear(math.prod(config.feature_shape), len(COMMANDS)),
        )
        # Channels-last conv weights make PyTorch's CPU conv and max-pool kernels several times
        # faster on these single-channel frames (README, Speed).
        # ``load_state_dict`` and ``.to(device)`` keep this layout.
        self.to(memory_format=torch.channels_last)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Last ReLU maps ``(N, 64, 15, 20)`` of preprocessed frames ``(N, 1, 120, 160)``.

        Raises:
            ValueError: if ``x`` is not ``(N, 1, height, width)``.
        """
        expected = (1, *self.config.frame_shape)
        if x.dim() != 4 or tuple(x.shape[1:]) != expected:
            raise ValueError(
                f"PerceptionNet expects preprocessed frames of shape (N, {', '.join(map(str, expected))}), "
                f"got {tuple(x.shape)}; raw (H, W) depth goes through preprocess_depth first"
            )
        maps = self.trunk(x.contiguous(memory_format=torch.channels_last))
        return maps.contiguous()  # the usual layout for whoever flattens or stores the maps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Command logits ``(N, 3)`` (0 left, 1 forward, 2 right); softmax gives the paper's output."""
        return self.head(self.features(x))


def _trunk_kernels(net: PerceptionNet) -> list[torch.Tensor]:
    return [m.weight for m in net.trunk if isinstance(m, nn.Conv2d)]


@torch.no_grad()
def symmetrize_kernels_(net: PerceptionNet) -> PerceptionNet:
    """Replace every conv kernel of ``net``'s trunk by the mean of itself and its left-right mirror.

    With such kernels the trunk is exactly left-right equivariant: the feature maps of a mirrored
    frame are the frame's maps mirrored along their width ('same' padding is symmetric, and the
    widths of every stage are even, as the config requires, so every 2 x 2 pooling window has
    its mirror image for a window).
    A control network can then see a frame and its mirror image for the price of one CNN pass
    (``DQNConfig.mirror_symmetric``). Training keeps the constraint by calling this after every
    step (``TrainConfig.mirror_symmetric``).
    """
    for w in _trunk_kernels(net):
        w.copy_((w + w.flip(-1)) / 2)
    return net


def is_mirror_symmetric(net: PerceptionNet, atol: float = 1e-6) -> bool:
    """Whether every conv kernel of ``net``'s trunk equals its left-right mirror (to ``atol``),
    i.e. whether its features of a mirrored frame are its features mirrored (:func:`symmetrize_kernels_`)."""
    return all(torch.allclose(w, w.flip(-1), atol=atol) for w in _trunk_kernels(net))
