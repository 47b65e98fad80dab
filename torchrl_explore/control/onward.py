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
Except where, at the dead end's mouth, it turns back the way it came (in a wide corridor it
takes either way out about as often): driving back along track older than the point it turned
round on, which headed another way than that point (the corridor before the dead end, not the
dead end's own way in), it is turned round again, the other way from the turn it just made,
until it faces within :data:`EXIT_RELEASE` degrees of the way it came in. Where the corridor is
too narrow to turn round in, the shield does not allow that, so the wrong turn is stopped before
it is made: driving out of the dead end (back along its way in), near its mouth, a turn away from
the heading of the corridor before it goes out as the turn towards it, or forward, until the
robot faces within :data:`MOUTH_ALIGNED` degrees of that heading.

The track is kept by distance driven (a point every :data:`SPACING` metres), so a camera that
gives frames faster than the simulator's steps keeps the same track.
"""

from __future__ import annotations

import math

import torch

from ..batched.motion import into_frame
from ..commands import FORWARD, LEFT, RIGHT
from ..worlds import wrap_angle

#: Metres of driving between two points of the track (about one step of the simulator).
SPACING = 0.12
#: Points the rule turns round on (48: the last 5.8 m driven).
TRAIL = 48
#: Points kept (256: the last 31 m driven): after a turn round, the track a dead end's way out
#: is checked against (:data:`SAME`): the way in, driven before the dead end's (up to 4 m deep)
#: two ways in and two out.
EXIT_TRAIL = 256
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
#: Degrees within which a piece of track heads the way the last turn round's did: while quiet,
#: driving back along it again is a dead end's way out, and goes on; driving back along a piece
#: that heads another way is the wrong turn out of one (back where the robot came from), and is
#: turned round again.
SAME = 60.0
#: Metres from the track of the corridor before a dead end within which a robot driving out of it
#: is at its mouth: a robot that cut the corner going in comes out more than a corridor's width
#: from where it drove.
MOUTH_RADIUS = 2.0
#: Degrees from the heading of the corridor before a dead end within which a robot at its mouth
#: faces along it: until then, a turn away from it (back where the robot came from) is not sent.
MOUTH_ALIGNED = 20.0
#: Degrees from the old point's heading within which a wrong turn out of a dead end is undone:
#: nearer than :data:`RELEASE`, so that the robot faces on along the corridor, not across it.
EXIT_RELEASE = 45.0


class OnwardRule:
    """The rule of this module for N robots: :meth:`move` with each frame's dead-reckoned
    displacement, then :meth:`__call__` with the shield's choice and what it allows."""

    def __init__(self, n: int, device: torch.device):
        self._track = torch.zeros(n, EXIT_TRAIL, 2, device=device)  # old positions, in the robot's frame
        self._heading = torch.zeros(n, EXIT_TRAIL, device=device)  # their headings (rad, unwrapped)
        self._kept = torch.zeros(n, EXIT_TRAIL, dtype=torch.bool, device=device)
        self._driven = torch.zeros(n, device=device)  # metres since the newest point
        self._turning = torch.zeros(n, device=device)  # +1 left, -1 right, 0 not turning round
        self._onward = torch.zeros(n, device=device)  # the heading to turn back to (rad)
        self._release = torch.full((n,), math.radians(RELEASE), device=device)  # how near it (rad) the turn ends
        self._hit_age = torch.zeros(n, dtype=torch.long, device=device)  # the last turn round's point, its age
        self._turned_for = torch.zeros(n, device=device)  # points driven while turning round
        self._quiet = torch.zeros(n, device=device)  # metres left before it may turn round again
        self._leaving = torch.zeros(n, dtype=torch.bool, device=device)  # driving out of a dead end
        self.turns = 0
        """Turns round begun so far."""
        self.exits = 0
        """Of those, wrong turns out of a dead end undone."""
        self.vetoes = 0
        """Wrong turns at a dead end's mouth not sent (:data:`MOUTH_ALIGNED`)."""

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the robots where ``mask`` (N,) is True (their episodes start again)."""
        self._kept[mask] = False
        self._driven[mask] = 0.0
        self._turning[mask] = 0.0
        self._quiet[mask] = 0.0
        self._leaving[mask] = False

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
        self._hit_age = self._hit_age + new
        lay = new[:, None]
        self._track = torch.where(lay[..., None], self._track.roll(1, 1), self._track)
        self._heading = torch.where(lay, self._heading.roll(1, 1), self._heading)
        self._kept = torch.where(lay, self._kept.roll(1, 1), self._kept)
        self._track[new, 0] = 0.0
        self._heading[new, 0] = 0.0
        self._kept[new, 0] = True

    def __call__(self, chosen: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        """The commands (N,) to run: ``chosen`` (the shield's), or the turn of a robot turning
        round where ``allowed`` (N, 3) lets it, or at a dead end's mouth the turn other than one
        back the way it came (:meth:`_at_the_mouth`)."""
        # the points old enough to count, where the robot is back, heading the other way
        heading = self._heading[:, MIN_AGE:]
        back = wrap_angle(heading).abs() > math.radians(BACK)
        distance = self._track[:, MIN_AGE:].square().sum(-1)
        near = distance < RADIUS ** 2
        hit = self._kept[:, MIN_AGE:] & near & back
        idle = self._turning == 0
        # free to turn round: on the last TRAIL points; while quiet (the last turn round was
        # less than QUIET metres ago): on the points older than the one it turned round on (the
        # way into the dead end and before it), where they headed another way than that one
        age = torch.arange(MIN_AGE, self._heading.shape[1], device=hit.device)
        recent = hit & (age < TRAIL)
        older = self._kept[:, MIN_AGE:] & (age > self._hit_age[:, None])
        same = wrap_angle(heading - self._onward[:, None]).abs() < math.radians(SAME)
        before = older & ~same
        elsewhere = before & near & back
        quiet = self._quiet > 0
        hit = torch.where(quiet[:, None], elsewhere, recent)
        begin = idle & hit.any(1)
        # the way it was turning: its heading now from the point MIN_AGE back (unwrapped); out of
        # a dead end, the other way (it undoes the wrong turn it just made)
        way = torch.where(self._heading[:, MIN_AGE] <= 0, 1.0, -1.0) * torch.where(quiet, -1.0, 1.0)
        self._turning = torch.where(begin, way, self._turning)
        first = hit.float().argmax(1, keepdim=True)
        self._onward = torch.where(begin, heading.gather(1, first)[:, 0], self._onward)
        self._hit_age = torch.where(begin, MIN_AGE + first[:, 0], self._hit_age)
        self._release = torch.where(begin, torch.where(quiet, math.radians(EXIT_RELEASE), math.radians(RELEASE)),
                                    self._release)
        self._turned_for = torch.where(begin, 0.0, self._turned_for)
        self._quiet = torch.where(begin, QUIET, self._quiet)
        # driving out of a dead end: back along the way in (the track older than the point the
        # robot turned round on, that headed as that point did), after driving in again and round
        # (MIN_AGE points at least since the turn round: sooner, it is still going round where it
        # turned); until past the mouth
        way_out = (older & same & near & back).any(1) & (self._turned_for > MIN_AGE)
        self._leaving = (self._leaving | way_out) & quiet & ~begin
        self.turns += int(begin.sum())
        self.exits += int((begin & quiet).sum())
        done = (wrap_angle(self._onward).abs() < self._release) | (self._turned_for > LONGEST)
        self._turning = torch.where(done, 0.0, self._turning)
        turn = torch.where(self._turning > 0, LEFT, RIGHT)
        use = (self._turning != 0) & allowed.gather(1, turn[:, None])[:, 0]
        return self._at_the_mouth(torch.where(use, turn, chosen), allowed, before & (distance < MOUTH_RADIUS ** 2))

    def _at_the_mouth(self, chosen: torch.Tensor, allowed: torch.Tensor, before: torch.Tensor) -> torch.Tensor:
        """Out of a dead end, near its mouth (``before`` (N, points): the track of the corridor
        before it within :data:`MOUTH_RADIUS`): a turn away from that corridor's heading is the way
        back, and the turn towards it goes out instead, or forward, where the shield allows
        either; facing along it, the robot is past the mouth."""
        heading = self._heading[:, MIN_AGE:]
        towards = wrap_angle(heading.gather(1, before.float().argmax(1, keepdim=True))[:, 0])
        mouth = self._leaving & (self._turning == 0) & before.any(1)
        self._leaving = self._leaving & ~(mouth & (towards.abs() < math.radians(MOUTH_ALIGNED)))
        mouth = mouth & (towards.abs() > math.radians(MOUTH_ALIGNED)) & (towards.abs() < math.radians(BACK))
        away, to = torch.where(towards > 0, RIGHT, LEFT), torch.where(towards > 0, LEFT, RIGHT)
        instead = torch.where(allowed.gather(1, to[:, None])[:, 0], to, FORWARD)
        veto = mouth & (chosen == away) & allowed.gather(1, instead[:, None])[:, 0]
        self.vetoes += int(veto.sum())
        return torch.where(veto, instead, chosen)


__all__ = ["BACK", "EXIT_RELEASE", "EXIT_TRAIL", "LONGEST", "MIN_AGE", "MOUTH_ALIGNED", "MOUTH_RADIUS", "OnwardRule", "QUIET", "RADIUS", "RELEASE", "SAME",
           "SPACING", "TRAIL"]
