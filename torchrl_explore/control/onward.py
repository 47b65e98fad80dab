"""Onward: a robot that finds itself driving back along its own track turns round again.

Why: in wide corridors the explorer's network sometimes turns round where it should turn a
corner (at an acute corner it misreads as a bay, or in a loop it stops half way) and then drives
back the way it came. It survives, and explores nothing: the goal counts such an episode as
``circling``, and the shield, which keeps robots off walls, cannot see it. The robot's own track
can: the path it drove the last few metres, by the same dead reckoning as the shield's memory.
Where the robot is within :data:`RADIUS` of a point of its track at least :data:`MIN_AGE`
points old and heads more than :data:`BACK` degrees away from the heading it had there, it is
driving back; it then turns on in the direction it was turning (completing the loop it began),
wherever the shield allows that turn, until it faces within :data:`RELEASE` degrees of the heading
it had there. Then it does not turn round again for :data:`QUIET` metres of driving: in a dead end,
where driving back is the only way on, the second time it finds itself driving out it goes on.

The track is kept by distance driven (a point every :data:`SPACING` metres), so a camera that
gives frames faster than the simulator's steps keeps the same track.
"""

from __future__ import annotations

import math

import torch

from ..batched.motion import into_frame
from ..commands import LEFT, RIGHT
from ..worlds import wrap_angle

#: Metres of driving between two points of the track (about one step of the simulator).
SPACING = 0.12
#: Points kept (48: the last 5.8 m driven).
TRAIL = 48
#: The youngest point that counts (16: 1.9 m back): younger ones are the corner just driven.
MIN_AGE = 16
#: Metres from an old point within which the robot is back where it was.
RADIUS = 1.0
#: Degrees between the robot's heading and the old point's above which it is driving back: a
#: corner of the sharpest kind the worlds have (60 degrees) turns the robot through 120.
BACK = 150.0
#: Degrees from the old point's heading within which the turn round is done.
RELEASE = 90.0
#: Points of driving after which a turn round the shield kept blocking is given up.
LONGEST = 24
#: Metres driven after a turn round before the next may begin: more than a turn round in a dead
#: end (1.5-4 m deep), back to its end and out again takes.
QUIET = 8.0


class OnwardRule:
    """The rule of this module for N robots: :meth:`move` with each frame's dead-reckoned
    displacement, then :meth:`__call__` with the shield's choice and what it allows."""

    def __init__(self, n: int, device: torch.device):
        self._track = torch.zeros(n, TRAIL, 2, device=device)  # old positions, in the robot's frame
        self._heading = torch.zeros(n, TRAIL, device=device)  # their headings (rad, unwrapped)
        self._kept = torch.zeros(n, TRAIL, dtype=torch.bool, device=device)
        self._driven = torch.zeros(n, device=device)  # metres since the newest point
        self._turning = torch.zeros(n, device=device)  # +1 left, -1 right, 0 not turning round
        self._onward = torch.zeros(n, device=device)  # the heading to turn back to (rad)
        self._turned_for = torch.zeros(n, device=device)  # points driven while turning round
        self._quiet = torch.zeros(n, device=device)  # metres left before it may turn round again
        self.turns = 0
        """Turns round begun so far."""

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the robots where ``mask`` (N,) is True (their episodes start again)."""
        self._kept[mask] = False
        self._driven[mask] = 0.0
        self._turning[mask] = 0.0
        self._quiet[mask] = 0.0

    def move(self, step: torch.Tensor) -> None:
        """Carry the track into each robot's frame after a displacement (N, 3: ahead, left, turn),
        and lay a new point where it has driven :data:`SPACING` since the last."""
        self._track = into_frame(self._track, step)
        self._heading = self._heading - step[:, 2:]
        self._onward = self._onward - step[:, 2]
        driven = step[:, :2].norm(dim=-1)
        self._driven = self._driven + driven
        self._quiet = (self._quiet - driven).clamp(min=0.0)
        new = self._driven >= SPACING
        self._driven = torch.where(new, 0.0, self._driven)
        self._turned_for = self._turned_for + new
        lay = new[:, None]
        self._track = torch.where(lay[..., None], self._track.roll(1, 1), self._track)
        self._heading = torch.where(lay, self._heading.roll(1, 1), self._heading)
        self._kept = torch.where(lay, self._kept.roll(1, 1), self._kept)
        self._track[new, 0] = 0.0
        self._heading[new, 0] = 0.0
        self._kept[new, 0] = True

    def __call__(self, chosen: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        """The commands (N,) to run: ``chosen`` (the shield's), or the turn of a robot turning
        round where ``allowed`` (N, 3) lets it."""
        # the points old enough to count, where the robot is back, heading the other way
        old = slice(MIN_AGE, None)
        back = wrap_angle(self._heading[:, old]).abs() > math.radians(BACK)
        near = self._track[:, old].square().sum(-1) < RADIUS ** 2
        hit = self._kept[:, old] & near & back
        begin = (self._turning == 0) & hit.any(1) & (self._quiet == 0)
        # the way it was turning: its heading now from the point MIN_AGE back (unwrapped)
        way = torch.where(self._heading[:, MIN_AGE] <= 0, 1.0, -1.0)
        self._turning = torch.where(begin, way, self._turning)
        first_hit = self._heading[:, old].gather(1, hit.float().argmax(1, keepdim=True))[:, 0]
        self._onward = torch.where(begin, first_hit, self._onward)
        self._turned_for = torch.where(begin, 0.0, self._turned_for)
        self._quiet = torch.where(begin, QUIET, self._quiet)
        self.turns += int(begin.sum())
        done = (wrap_angle(self._onward).abs() < math.radians(RELEASE)) | (self._turned_for > LONGEST)
        self._turning = torch.where(done, 0.0, self._turning)
        turn = torch.where(self._turning > 0, LEFT, RIGHT)
        use = (self._turning != 0) & allowed.gather(1, turn[:, None])[:, 0]
        return torch.where(use, turn, chosen)


__all__ = ["BACK", "LONGEST", "MIN_AGE", "OnwardRule", "QUIET", "RADIUS", "RELEASE", "SPACING", "TRAIL"]
