"""The expert teleoperator for N robots at once: the tensor form of :class:`~torchrl_explore.teleop.Expert`.

Its command for every robot's pose is a label the batched env can hand out with each frame
(``BatchedCorridorEnv(..., expert=True)``): the trainer's expert-margin loss pulls the Q-network
towards it on the states the learner itself visits (DAgger's data, DQfD's loss). The rule is the
numpy expert's: pure pursuit of the route point ``lookahead`` ahead, a dead band of ``dead_band``
radians, ``tight_dead_band`` where the route within the lookahead passes closer than
``tight_clearance`` to a wall or obstacle (tested, as there, at route points every 0.1 m), and
with ``wide_corners`` the pursuit point moved to the outer side of a bend ahead (tests compare
the two).
"""

from __future__ import annotations

import math

import torch

from ..commands import FORWARD, LEFT, RIGHT
from ..teleop.expert import ExpertConfig
from ..worlds import wrap_angle
from . import motion, progress
from .pack import PackedWorlds

#: Route points tested for a narrow gap are this far apart, metres (the numpy expert's grid).
_GAP_STEP = 0.1


def expert_actions(packed: PackedWorlds, index: torch.Tensor, pose: torch.Tensor, s: torch.Tensor,
                   config: ExpertConfig = ExpertConfig()) -> torch.Tensor:
    """The expert's command (N,) int64 for poses (N, 3) in worlds ``index`` (N,): 0 left, 1 forward, 2 right.

    ``s`` (N,) is each pose's arc length on its route (:func:`~.progress.project`; the env keeps it
    as ``route_s``). ``config.label_noise`` is not applied: these are labels, not a driver's slips.
    """
    target = progress.point_at(packed, index, s + config.lookahead)
    if config.wide_corners:
        target = _outer_side(packed, index, s, target, config)
    err = wrap_angle(torch.atan2(target[:, 1] - pose[:, 1], target[:, 0] - pose[:, 0]) - pose[:, 2])
    band = torch.where(_in_gap(packed, index, s, config), config.tight_dead_band, config.dead_band)
    return torch.where(err > band, LEFT, torch.where(err < -band, RIGHT, FORWARD))


def _outer_side(packed: PackedWorlds, index: torch.Tensor, s: torch.Tensor, target: torch.Tensor,
                config: ExpertConfig) -> torch.Tensor:
    """The pursuit points ``target`` (N, 3) moved towards the outside of the route's bend within
    ``corner_view`` of arc length ``s``: the numpy expert's ``wide_corners`` rule."""
    turn = wrap_angle(progress.point_at(packed, index, s + config.corner_view)[:, 2] - progress.point_at(packed, index, s)[:, 2])
    room = (motion.clearance(packed, index, target[:, :2]) - config.tight_clearance).clamp(min=0)
    shift = -torch.copysign(config.wide_corners * (turn.abs() / (math.pi / 2)).clamp(max=1) * room, turn)
    heading = target[:, 2]
    return torch.stack([target[:, 0] - shift * torch.sin(heading), target[:, 1] + shift * torch.cos(heading), heading], -1)


def _in_gap(packed: PackedWorlds, index: torch.Tensor, s: torch.Tensor, config: ExpertConfig) -> torch.Tensor:
    """Whether a narrow route point lies within ``lookahead`` behind or ahead of arc length ``s``
    (N,): the numpy expert's test, on its grid of route points every 0.1 m from the route's start."""
    count = torch.ceil(packed.route_length[index, None] / _GAP_STEP)  # points of np.arange(0, length, 0.1)
    reach = int(config.lookahead / _GAP_STEP) + 2
    j = torch.floor(s / _GAP_STEP)[:, None] + torch.arange(-reach, reach + 1, device=s.device)
    j = torch.where(packed.loop[index, None], torch.remainder(j, count), j)
    n, k = j.shape
    grid, each = (j * _GAP_STEP).flatten(), index.repeat_interleave(k)
    ahead = progress.advance(packed, each, s.repeat_interleave(k), grid).view(n, k)
    near = (ahead.abs() <= config.lookahead) & (j >= 0) & (j < count)
    points = progress.point_at(packed, each, grid)[:, :2].view(n, k, 2)
    return (near & (motion.clearance(packed, index, points) < config.tight_clearance)).any(-1)


__all__ = ["expert_actions"]
