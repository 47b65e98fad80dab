"""How a Kinect v1's depth errs: range-dependent axial noise and missing pixels.

Perception training corrupts its batches with this model (so the CNN learns to read a real
sensor's frames), and ``evaluate --depth-noise kinect`` corrupts every frame a policy sees with
the same one (so the results table shows what a real sensor costs). The simulator's frames are
exact; the env's own rules (the 0.6 m minimum depth) keep reading the exact frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .model import has_reading


def kinect_noise_sigma(depth: torch.Tensor) -> torch.Tensor:
    """Axial noise standard deviation of a Kinect v1 at depth ``depth`` metres (Nguyen et al. 2012)."""
    return 0.0012 + 0.0019 * (depth - 0.4) ** 2


@dataclass(frozen=True)
class KinectNoise:
    """The noise model's two knobs; the defaults are perception training's.

    Args:
        scale: multiplier of the Kinect v1 axial noise sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m
            (Nguyen, Izadi & Lovell 2012) added to valid pixels; 0 disables it.
        missing_max: each frame loses a fraction, drawn uniformly in [0, missing_max], of its
            pixels (set to 0, "no reading"), as a Kinect does on edges and dark or shiny surfaces.
    """

    scale: float = 1.0
    missing_max: float = 0.05

    def corrupt(self, depth: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """``depth`` (..., H, W) metres, corrupted; holes (0 or NaN) stay holes.

        Args:
            depth: one frame or a batch of them; not modified (returned as is when both knobs are 0).
            generator: the random source (seeded, for reproducible training and evaluation).
        """
        valid = has_reading(depth)
        if self.scale > 0:
            noise = torch.randn(depth.shape, generator=generator, device=depth.device)
            noisy = depth + self.scale * kinect_noise_sigma(depth) * noise
            # Noise must not turn a reading into "no reading" (<= 0) nor a hole into a reading.
            depth = torch.where(valid, noisy.clamp_min(1e-3), depth)
        if self.missing_max > 0:
            rate = torch.rand(depth.shape[:-2] + (1, 1), generator=generator, device=depth.device) * self.missing_max
            holes = torch.rand(depth.shape, generator=generator, device=depth.device) < rate
            depth = depth.masked_fill(holes, 0.0)
        return depth


class FrameNoise:
    """Corrupts one float32 numpy frame at a time, from its own generator seeded ``seed``.

    Args:
        model: the noise model.
        seed: seeds the generator; the same seed gives the same corruption of the same frames.
    """

    def __init__(self, model: KinectNoise, seed: int):
        self.model = model
        self.generator = torch.Generator().manual_seed(seed)

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        return self.model.corrupt(torch.from_numpy(depth), self.generator).numpy()


DEPTH_NOISE = {"kinect": KinectNoise()}
"""Named noise models for ``evaluate --depth-noise``."""
