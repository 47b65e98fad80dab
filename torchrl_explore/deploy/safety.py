"""When a driving policy must not drive: the stop rules shared by ``drive`` and ``drive-bag``.

A stop is the zero Twist. The node publishes one

- ``stale``: when the newest depth frame arrived more than ``stale_after`` seconds ago (the camera
  or the network stalled: the policy would be driving blind);
- ``near_obstacle``: when the nearest valid reading of the policy's input frame is under
  ``stop_distance``: the training episodes ended there, so the policy has never learnt what to do
  that close; stopping is better than a crash;
- ``no_reading``: when the frame has no valid reading at all (a Kinect reports 0 both beyond its
  range and nearer than about 0.5 m, so a blank frame may be a wall at the lens);
- ``signal``: on SIGINT / SIGTERM, as its last message;
- ``bad_frame``: before it exits on a frame it cannot read (unknown encoding, size);
- ``exit``: before it exits for any other reason.

``drive-bag`` applies the two frame rules to each recorded frame, so its output is what the node
would have published.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..envs.corridor_env import EnvConfig

STALE, NEAR_OBSTACLE, NO_READING, SIGNAL, BAD_FRAME, EXIT = (
    "stale", "near_obstacle", "no_reading", "signal", "bad_frame", "exit")
#: Every reason for a stop, in the order above.
STOP_REASONS = (STALE, NEAR_OBSTACLE, NO_READING, SIGNAL, BAD_FRAME, EXIT)


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the stop rules."""

    stale_after: float = 0.5
    """A frame older than this is stale, seconds (one control period of the simulator)."""
    stop_distance: float = EnvConfig().min_depth
    """Stop when the nearest valid reading is nearer, metres (the episodes' own crash rule, 0.6 m)."""

    def __post_init__(self):
        if not self.stale_after > 0 or not self.stop_distance >= 0:
            raise ValueError(f"SafetyConfig: stale_after must be > 0 s and stop_distance >= 0 m, got "
                             f"{self.stale_after} and {self.stop_distance}")


def frame_stop(frame: np.ndarray, config: SafetyConfig) -> str | None:
    """Why a policy input frame (metres, NaN = no reading) calls for a stop, or None to drive."""
    valid = frame[np.isfinite(frame)]
    if valid.size == 0:
        return NO_READING
    return NEAR_OBSTACLE if float(valid.min()) < config.stop_distance else None


__all__ = ["BAD_FRAME", "EXIT", "NEAR_OBSTACLE", "NO_READING", "SIGNAL", "STALE", "STOP_REASONS", "SafetyConfig",
           "frame_stop"]
