"""A safety shield between the Q-network and the wheels: what the camera saw, remembered.

Why: the explorer's crashes come where something it saw a few steps ago has left the 57-degree
view (an obstacle just past a corner, a wall beside it) and the Q-network, which reads the frame in
front of it, turns back into it. A robot knows more than its last frame: the frames before it and
how it moved since. The shield keeps, for every robot, the nearest obstacle reading of each image
column of its last ``memory`` frames as points on the floor, moved into the robot's frame as it
drives (dead reckoning with the pybullet robot's measured response to each command,
:data:`~torchrl_explore.batched.motion.COMMAND_RESPONSE`). Neighbouring columns' points that lie
near each other are joined into one surface (``fill``), and a point whose neighbour is far
beyond it, or sees nothing, casts a short shadow behind it (``shadow``): a wall's end seen
against the far side of a corner hides where the wall goes next. A surface seen at the view's
edge is taken to go on past it (``extend``), except where a later frame sees through it
(``carve``). Before a command goes out it looks
ahead along every sequence of ``horizon`` commands, each then held for ``hold`` steps more, and
counts per sequence the steps before a remembered point would be in view nearer than the env's
``min_depth`` (plus ``margin``) or touch the base. The commands with a sequence that stays clear
all the way are allowed, and of those the one with the highest Q-value goes out; where none has
one, the command whose sequence stays clear longest, then keeps furthest from what is in the way.
Where the network's own command is allowed (nearly always) nothing changes. With ``onward`` (the
default) a robot that finds itself driving back along its own track turns round again, where the
shield allows it (:mod:`~torchrl_explore.control.onward`).

It sees nothing the robot does not: the depth frames and its own commands, no map, no route, no
pose. What it cannot see, past those guesses, it takes as free (it never stops the robot, which
the env ends as ``stuck``), and what it remembers is what the camera read: a depth frame of the
wrong geometry (another camera, another field of view) breaks it, as it breaks the CNN.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

from ..batched.motion import COMMAND_RESPONSE, into_frame, step_poses
from ..batched.render import column_lateral, row_background
from ..checks import is_number, is_whole, refuse_unknown_options
from ..commands import REST
from ..perception.depth_noise import kinect_noise_sigma
from ..perception.model import has_reading
from ..sim.config import CameraConfig, RobotConfig, SimConfig
from .onward import OnwardRule

#: A surface at the view's edge is followed through the edge column and the one this many kept
#: columns further in; if they are more than ``EDGE_JUMP`` metres apart it is not one surface.
EDGE_SPAN = 4
EDGE_JUMP = 0.3
#: ... and only where it is straight: the two halves of that span (edge to middle column, middle
#: to inner) turn by less than this many degrees. A round obstacle cut by the view's edge turns
#: away (a 0.2 m cylinder 1 m off, cut through its middle, by 11 degrees), and its tangent,
#: followed on, would wall off the way past it. A flat wall's halves are in line, and through the
#: Kinect noise model they stay within this: driving complex_world, 95% of the edges the jump test
#: passes are followed on, on exact frames as through the noise.
EDGE_BEND = 10.0
#: Two neighbouring kept columns' readings less than ``FILL_JUMP`` metres apart are taken as one
#: surface (``ShieldConfig.fill``). Where they are not (a box's edge, the wall behind it), what
#: lies between them is the box's shadow, unseen, and a gap that short is no way through: driving
#: between two walls takes 0.33 m each side of the camera's line (the 0.6 m rule at the edge of a
#: 57-degree view), 0.66 m in all.
FILL_JUMP = 0.5
#: Spacing (m) of the points laid along a surface: past the view's edge (``ShieldConfig.extend``)
#: and between two neighbouring kept columns (``ShieldConfig.fill``).
EXTEND_SPACING = 0.05
#: Metres by which a later frame must read further than a guessed point, in the columns either
#: side of it, to see through it (``ShieldConfig.carve``): more than the dead reckoning drifts
#: over a memory's 2 m and the Kinect's depth noise (2.6 cm at 4 m).
CARVE_SLACK = 0.15
#: Where (m) the look-ahead puts the points that do not count: out of reach of every pose.
FAR = 1e6
#: Points x poses the look-ahead takes at a time (robots are grouped to stay under it).
LOOK_AHEAD_CHUNK = 1 << 18

#: A pixel reads an obstacle when it is nearer than the floor (or the empty view) its row would
#: see with nothing in the way, by ``FLOOR_SLACK`` metres plus ``FLOOR_SIGMAS`` times a Kinect
#: v1's depth noise at that range: the noise grows with range (sigma 2.6 cm at 4 m), and with a
#: fixed 2 cm a real sensor's far floor reads as obstacles (about one pixel in seven), which the
#: memory then carries within reach. At 5 sigma a pixel of floor reads as one about 3 times in
#: 10 million; on exact frames nothing within 3.9 m changes (an obstacle's face reads the same
#: depth in every row of its column, and the rows above the floor line clear the margin).
FLOOR_SLACK = 0.02
FLOOR_SIGMAS = 5.0


@dataclass(frozen=True)
class ShieldConfig:
    """How much the shield remembers and how far it looks; a policy file may carry one."""

    memory: int = 16
    """Frames remembered (the newest included): 16 steps are 2 m of driving."""
    horizon: int = 3
    """Commands looked ahead: every one of the 3 ** horizon sequences is checked."""
    hold: int = 5
    """Steps more that each sequence holds its last command: a turn away from a wall takes 5
    steps of 0.3 rad to face along it, more than a horizon can branch over."""
    margin: float = 0.05
    """Metres kept beyond the env's ``min_depth``, for the dead reckoning's drift."""
    contact_margin: float = 0.03
    """Metres kept beyond the base radius from any remembered point."""
    column_stride: int = 4
    """Every how many image columns one point is kept (4: 40 points a frame, 2.7 cm apart at 1 m)."""
    extend: float = 0.5
    """Metres a surface seen at either edge of the view is taken to go on beyond it, where it is
    straight there (:data:`EDGE_BEND`): the wall a robot closes on at a slant is nearest just
    outside the view, where no frame has seen it yet."""
    fill: bool = True
    """Take the readings of two neighbouring kept columns less than ``FILL_JUMP`` apart as one
    surface, with points every ``EXTEND_SPACING`` between them. A wall seen at a slant (the far
    side of a corner, as the robot turns in beside it) gives one point every 0.1-0.3 m, and the
    edge of the view slips between them; where the readings jump (a box's edge before the wall
    behind it) the points lie in the box's shadow, which no frame has seen either."""
    shadow: float = 0.3
    """Metres a reading beside a further one (more than ``FILL_JUMP`` on) or none is taken to go
    on behind itself, along its ray: the end of a wall seen against the far side of a corner hides
    where the wall goes next, and a robot that turns in beside the corner meets it there."""
    carve: bool = True
    """Drop a point of a surface followed past the view's edge (``extend``) that a later frame
    sees through: the columns either side of it read, by more than :data:`CARVE_SLACK`, further
    than it (or nothing). A box's face seen at the view's edge, followed on, goes on past the
    box's corner into the gap beside it; the frames that look into the gap read the wall beyond.
    The ``fill`` and ``shadow`` points stay: dropped the same way, the tight rings' corners,
    which they keep the robot off, crashed it twice as often."""
    onward: bool = True
    """Turn round again where the robot finds itself driving back along its own track, then not
    again for a while (:mod:`~torchrl_explore.control.onward`): in wide corridors the network
    sometimes turns round where it should turn a corner, and then explores nothing."""

    def __post_init__(self):
        for name, least in (("memory", 1), ("horizon", 1), ("hold", 0), ("column_stride", 1)):
            value = getattr(self, name)
            if not is_whole(value) or value < least:
                raise ValueError(f"ShieldConfig.{name} must be a whole number >= {least}, got {value!r}")
        if self.horizon > 5 or self.hold > 20:
            raise ValueError(f"ShieldConfig.horizon must be at most 5 (3 ** horizon sequences) and hold at most 20, "
                             f"got {self.horizon} and {self.hold}")
        for name in ("fill", "carve", "onward"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ShieldConfig.{name} must be true or false, got {getattr(self, name)!r}")
        for name, top in (("margin", 1), ("contact_margin", 1), ("extend", 2), ("shadow", 1)):
            value = getattr(self, name)
            if not is_number(value) or not 0 <= value < top:
                raise ValueError(f"ShieldConfig.{name} must be a number of metres in [0, {top}), got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ShieldConfig":
        """A config from its :meth:`to_dict`; an unknown key is refused, by name."""
        if not isinstance(d, dict):
            raise ValueError(f"a shield config must be a JSON object, got {d!r}")
        refuse_unknown_options(d, cls, "shield")
        return cls(**d)


class DepthShield:
    """The shield of :class:`ShieldConfig` for N robots at once (one, for the pybullet env).

    Call it with each step's frames, the network's Q-values and the command each robot ran since
    its last frame (:data:`~torchrl_explore.commands.REST` at an episode's first); it returns the
    commands to run. :meth:`reset` forgets robots whose episode starts again.

    Its motion model is the simulated robot's (0.25 m/s, 0.6 rad/s, measured per 0.5 s command):
    on a robot driven at other speeds its memory and look-ahead would be wrong.

    Args:
        config: memory and look-ahead.
        min_depth: the env's crash distance (``EnvConfig.min_depth``).
        camera: the camera the frames come from (field of view, mount, floor).
        robot: its base radius.
        period: seconds of one command of the motion model (the simulator's control period).
    """

    def __init__(self, config: ShieldConfig = ShieldConfig(), min_depth: float = 0.6,
                 camera: CameraConfig = CameraConfig(), robot: RobotConfig = RobotConfig(),
                 period: float = SimConfig().control_period):
        self.config = config
        self.camera = camera
        self.period = period
        self.limit = min_depth + config.margin
        self.contact = robot.base_radius + config.contact_margin
        self.tan_h = math.tan(math.radians(camera.horizontal_fov_deg) / 2)
        #: no point further from the base (m) can come inside ``min_depth`` of the eye or touch the
        #: base within the horizon: the look-ahead leaves those out (the widest step is 0.127 m)
        self.reach = 0.13 * (config.horizon + config.hold) + camera.mount_forward + max(
            self.limit * math.hypot(1, self.tan_h), self.contact)
        #: the first command of each look-ahead sequence (:meth:`_look_ahead`'s order)
        self.first = torch.arange(3 ** config.horizon) // 3 ** (config.horizon - 1)
        plans, self._steps_of = _plans(config.horizon, config.hold, torch.tensor(COMMAND_RESPONSE))
        #: per command before: every look-ahead pose's view of a point p as p @ rotate - offset
        self._rotate, self._offset = _pose_views(plans)
        self._points = None  # (N, memory, columns, 2) floor points in each robot's frame
        self._onward = None  # the robots' tracks (OnwardRule), where the config turns them round
        #: how far past the view's edges (m) a surface seen there is taken to go on
        self._edge_reach = torch.arange(1, int(config.extend / EXTEND_SPACING) + 1) * EXTEND_SPACING
        #: where between two neighbouring columns' points (m from the first) the fill lays points
        self._fill_at = torch.arange(1, math.ceil(FILL_JUMP / EXTEND_SPACING) if config.fill else 1) * EXTEND_SPACING
        #: how far behind a reading (m) its shadow is taken to be solid
        self._shadow_at = torch.arange(1, int(round(config.shadow / EXTEND_SPACING)) + 1) * EXTEND_SPACING
        self.overrides = 0
        """Commands changed so far (the network's own command was not allowed)."""
        self.decisions = 0

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forget everything (``mask`` None) or the robots where ``mask`` (N,) is True."""
        if self._points is None:
            return
        if mask is None:
            self._points = None
        else:
            self._valid[mask] = False
            self._previous[mask] = REST
            if self._onward is not None:
                self._onward.reset(mask)

    def __call__(self, depth: torch.Tensor, action_value: torch.Tensor, last_action: torch.Tensor,
                 elapsed: float | None = None) -> torch.Tensor:
        """The commands (N,) to run: per robot the allowed command with the highest Q-value.

        Args:
            depth: (N, H, W) this step's frames, metres (NaN: no reading).
            action_value: (N, 3) the network's Q-values of left, forward, right.
            last_action: (N,) the command run since each robot's last frame, or REST.
            elapsed: seconds the last command ran since the last frame (a robot's camera gives
                frames faster than the simulator's 0.5 s steps); ``None``: one control period.
        """
        self._remember(depth, last_action, elapsed)
        steps, room = self._look_ahead()  # (N, sequences) each
        first = self.first.to(steps.device)
        # a sequence's rank: its clear steps, then (a fraction below 1) how near it comes
        rank = steps + torch.sigmoid(room)
        best = torch.stack([rank[:, first == c].amax(1) for c in range(3)], 1)  # (N, 3)
        clear = best >= self.config.horizon + self.config.hold
        # where a command stays clear all the way, the network chooses among those; where none
        # does, the one that stays clear longest, then keeps furthest from what is in the way
        allowed = torch.where(clear.any(1, keepdim=True), clear, best == best.amax(1, keepdim=True))
        chosen = torch.where(allowed, action_value, torch.full_like(action_value, -math.inf)).argmax(-1)
        if self._onward is not None:  # a robot driving back along its track turns round again
            chosen = self._onward(chosen, allowed)
        self.decisions += int(chosen.numel())
        self.overrides += int((chosen != action_value.argmax(-1)).sum())
        return chosen

    # -- memory ------------------------------------------------------------------------------------
    def _remember(self, depth: torch.Tensor, last_action: torch.Tensor, elapsed: float | None = None) -> None:
        n, h, w = depth.shape
        if (h, w) != (self.camera.height, self.camera.width):
            raise ValueError(f"the shield reads {self.camera.height}x{self.camera.width} frames, got {h}x{w}")
        stride, device = self.config.column_stride, depth.device
        if self._points is None or self._points.shape[0] != n or self._points.device != device:
            kept = len(range(0, w, stride))
            columns = kept + 2 * len(self._edge_reach) + (kept - 1) * len(self._fill_at) + kept * len(self._shadow_at)
            self._points = torch.zeros(n, self.config.memory, columns, 2, device=device)
            self._valid = torch.zeros(n, self.config.memory, columns, dtype=torch.bool, device=device)
            self._previous = torch.full((n,), REST, dtype=torch.long, device=device)
            self._onward = OnwardRule(n, device) if self.config.onward else None
            self._response = torch.tensor(COMMAND_RESPONSE, device=device)
            self._rotate, self._offset, self._steps_of = (
                t.to(device) for t in (self._rotate, self._offset, self._steps_of))
            self._lateral = column_lateral(self.camera).to(device)[::stride]
            background = row_background(self.camera).to(device)
            self._floor_line = background - FLOOR_SLACK - FLOOR_SIGMAS * kinect_noise_sigma(background)
        last_action = last_action.to(device=device, dtype=torch.long)
        moved = last_action != REST
        step = torch.where(moved[:, None], self._response[self._previous, last_action.clamp(max=2)], 0.0)
        if elapsed is not None:  # part of a step (or more): the same motion, for that long
            step = step * (max(float(elapsed), 0.0) / self.period)
        self._points = into_frame(self._points, step)
        if self._onward is not None:
            self._onward.move(step)
        self._previous = torch.where(moved, last_action, self._previous)
        # the oldest frame makes room for this one
        self._points = self._points.roll(1, 1)
        self._valid = self._valid.roll(1, 1)
        near, seen = self._scan(depth[:, :, ::stride])
        f = self.camera.mount_forward
        if self.config.carve:  # the older frames' surfaces past the view's edge this frame sees through
            past_edge = slice(near.shape[1], near.shape[1] + 2 * len(self._edge_reach))
            reads = torch.where(seen, near, self.camera.max_range)
            self._valid[:, 1:, past_edge] &= ~_seen_through(self._points[:, 1:, past_edge], reads, self._lateral, f)
        points = torch.stack([f + near, near * self._lateral], -1)  # (N, columns, 2)
        half = EDGE_SPAN // 2
        edges = [_extend(points[:, [i, m, j]], seen[:, i] & seen[:, m] & seen[:, j], self._edge_reach)
                 for i, m, j in ((0, half, EDGE_SPAN), (-1, -1 - half, -1 - EDGE_SPAN))]
        extra = edges + [_fill(points, seen, self._fill_at), _shadow(points, seen, f, self._shadow_at)]
        self._points[:, 0] = torch.cat([points] + [e[0] for e in extra], 1)
        self._valid[:, 0] = torch.cat([seen] + [e[1] for e in extra], 1)

    def _scan(self, depth: torch.Tensor):
        """Per column the nearest reading nearer than the floor (N, columns), and whether there is one
        (a hole, 0 or NaN, is no reading)."""
        obstacle = has_reading(depth) & (depth < self._floor_line[None, :, None])
        near = torch.where(obstacle, depth, torch.full_like(depth, math.inf)).amin(1)
        seen = torch.isfinite(near)
        return torch.where(seen, near, 0.0), seen

    # -- look-ahead --------------------------------------------------------------------------------
    def _look_ahead(self) -> tuple[torch.Tensor, torch.Tensor]:
        """For each command sequence (N, 3 ** horizon; sequence ``i``'s first command is
        ``i // 3 ** (horizon - 1)``): how many of its steps stay clear of every remembered point,
        and its room, the least over its steps of how far (m) the nearest point in view is beyond
        ``min_depth`` + margin or the nearest point beyond the base's reach (negative: inside).
        The sequences' poses depend only on the command before them (:func:`_plans`), so every
        point is seen from every pose at once, in one batched matrix product."""
        n, device = self._points.shape[0], self._points.device
        points, valid = self._points.reshape(n, -1, 2), self._valid.reshape(n, -1)
        # only the points within reach, packed to the front (the cost grows with the points checked)
        valid = valid & (points.square().sum(-1) < self.reach ** 2)
        kept = max(int(valid.sum(1).max()), 1)
        order = valid.to(torch.uint8).argsort(dim=1, descending=True, stable=True)[:, :kept]
        points = points.gather(1, order[..., None].expand(n, kept, 2))  # (N, K, 2)
        # a point that does not count is put out of reach of every pose
        points = torch.where(valid.gather(1, order)[..., None], points, torch.full((), FAR, device=device))
        # every distinct pose of the sequences' steps, from each robot's last command
        rotate, offset = self._rotate[self._previous], self._offset[self._previous]  # (N, 2, 2P), (N, 2P)
        # on a CPU robots a few at a time: all at once would spill the points-by-poses arrays out
        # of its cache (64 robots: twice as slow as the loop over steps this replaced)
        chunk = n if device.type == "cuda" else max(1, LOOK_AHEAD_CHUNK // (kept * offset.shape[1] // 2))
        room = torch.cat([self._room(points[i:i + chunk], rotate[i:i + chunk], offset[i:i + chunk])
                          for i in range(0, n, chunk)])
        here = room[:, self._steps_of]  # (N, sequences, steps)
        steps = (here >= 0).long().cumprod(-1).sum(-1)
        return steps, here.amin(-1)

    def _room(self, points: torch.Tensor, rotate: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """(n, P): from each of P poses (their :func:`_pose_views`, (n, 2, 2P) and (n, 2P)), how far
        (m) the nearest of the points (n, K, 2) in view is beyond ``min_depth`` + margin or the
        nearest beyond the base's reach (negative: inside)."""
        seen = torch.bmm(points, rotate) - offset[:, None]  # (n, K, 2P): ahead, then side
        poses = offset.shape[1] // 2
        ahead, side = seen[..., :poses], seen[..., poses:]
        depth = ahead - self.camera.mount_forward  # planar depth from the eye
        in_view = (depth > 0) & (side.abs() <= depth * self.tan_h)
        view_room = torch.where(in_view, depth, torch.full((), math.inf, device=depth.device)).amin(1) - self.limit
        base_room = seen.square().unflatten(-1, (2, poses)).sum(2).amin(1).sqrt() - self.contact
        return torch.minimum(view_room, base_room)


def _plans(horizon: int, hold: int, response: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every pose the look-ahead can reach, from (0, 0, 0), for each command before it (0-2 or
    :data:`~torchrl_explore.commands.REST`; the motion model's response to a command depends on
    the one before): (4, P, 3), the distinct poses of the sequences' steps (3, then 9, then 3 **
    horizon a step), and (3 ** horizon, horizon + hold) which of them each sequence's steps are
    (``horizon`` commands branching, the last then held ``hold`` steps)."""
    plans, steps_of, pose, previous, first = [], [], torch.zeros(4, 1, 3), torch.arange(4)[:, None], 0
    sequences = torch.arange(3 ** horizon)
    for k in range(horizon + hold):
        if k < horizon:  # every branch splits into the three commands
            branches = pose.shape[1] * 3
            action = torch.arange(3).repeat(pose.shape[1])[None].expand(4, branches)
            pose, previous = pose.repeat_interleave(3, 1), previous.repeat_interleave(3, 1)
        else:  # then holds its last command
            action = previous
        pose = step_poses(pose, previous, action, response)
        previous = action
        plans.append(pose)
        steps_of.append(first + sequences // 3 ** (horizon - min(k + 1, horizon)))
        first += pose.shape[1]
    return torch.cat(plans, 1), torch.stack(steps_of, 1)


def _pose_views(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Poses (..., P, 3) as what turns a point p into its (ahead, side) from each of them:
    R(-yaw) (p - (x, y)) = p @ rotate - offset, with rotate (..., 2, 2P) and offset (..., 2P)
    (the P aheads, then the P sides), so that all poses see all points in one matrix product."""
    cos, sin = torch.cos(pose[..., 2]), torch.sin(pose[..., 2])
    rotate = torch.cat([torch.stack([cos, sin], -2), torch.stack([-sin, cos], -2)], -1)
    offset = torch.cat([pose[..., 0] * cos + pose[..., 1] * sin, pose[..., 1] * cos - pose[..., 0] * sin], -1)
    return rotate, offset


def _extend(span: torch.Tensor, valid: torch.Tensor, reach: torch.Tensor):
    """Points (N, R, 2) along the surface through an edge column's point and one further in
    (``span``: (N, 3, 2), the edge's, the middle column's and the inner one's), past the edge by
    ``reach`` (R,) metres, and whether they count (N, R): only where the columns see it, the
    edge's and the inner one's are near each other (one surface, not a jump from a near box to
    a far wall) and the surface is straight (its halves turn by under ``EDGE_BEND``)."""
    edge, mid, inner = span.unbind(1)
    along = edge - inner
    length = along.norm(dim=-1)
    outer, core = edge - mid, mid - inner
    turn = (outer * core).sum(-1) / (outer.norm(dim=-1) * core.norm(dim=-1)).clamp(min=1e-8)
    ok = valid & (length < EDGE_JUMP) & (length > 1e-4) & (turn > math.cos(math.radians(EDGE_BEND)))
    direction = along / length[:, None].clamp(min=1e-4)
    reach = reach.to(edge.device)
    return edge[:, None] + direction[:, None] * reach[None, :, None], ok[:, None].expand(-1, reach.numel())


def _seen_through(points: torch.Tensor, reads: torch.Tensor, lateral: torch.Tensor, eye: float) -> torch.Tensor:
    """Which points (N, ..., 2: ahead of the base, left) lie between the kept columns of a frame
    whose nearest readings are ``reads`` (N, C; nothing seen: the camera's range) and nearer than
    both columns either side of them by :data:`CARVE_SLACK`; ``lateral`` (C,) is each kept
    column's leftward offset per metre of depth (evenly spaced, the first the leftmost), ``eye``
    the camera's metres ahead of the base."""
    depth = points[..., 0] - eye
    ratio = points[..., 1] / depth.clamp(min=1e-4)
    at = (lateral[0] - ratio) / (lateral[0] - lateral[1])  # fractional kept column
    inside = (depth > 0) & (at >= 0) & (at <= lateral.numel() - 1)
    left = at.clamp(0, lateral.numel() - 1).floor().long()
    right = (left + 1).clamp(max=lateral.numel() - 1)
    far = torch.minimum(reads.gather(1, left.flatten(1)), reads.gather(1, right.flatten(1))).view_as(depth)
    return inside & (depth < far - CARVE_SLACK)


def _fill(points: torch.Tensor, seen: torch.Tensor, at: torch.Tensor):
    """Points (N, (C - 1) * F, 2) between each two neighbouring columns' points (N, C, 2), ``at``
    (F,) metres from the first towards the second, and whether they count: where both columns
    see something less than ``FILL_JUMP`` apart, and short of the second."""
    start, along = points[:, :-1], points[:, 1:] - points[:, :-1]
    length = along.norm(dim=-1, keepdim=True)  # (N, C - 1, 1)
    at = at.to(points.device)
    filled = start[:, :, None] + (along / length.clamp(min=1e-4))[:, :, None] * at[None, None, :, None]
    ok = (seen[:, :-1] & seen[:, 1:])[..., None] & (length < FILL_JUMP) & (at[None, None] < length)
    return filled.flatten(1, 2), ok.flatten(1, 2)


def _shadow(points: torch.Tensor, seen: torch.Tensor, eye: float, at: torch.Tensor):
    """Points (N, C * F, 2) behind each column's point (N, C, 2), ``at`` (F,) metres on along its
    ray from the eye (``eye`` metres ahead of the base), and whether they count: where a
    neighbouring column, on either side, sees nothing, or something more than ``FILL_JUMP`` from
    it and further from the eye (one shadow a column, whichever side casts it)."""
    ray = points - points.new_tensor([eye, 0.0])
    reach = ray.norm(dim=-1)  # (N, C)
    apart = (points[:, 1:] - points[:, :-1]).norm(dim=-1) >= FILL_JUMP  # (N, C - 1)
    right_beyond = ~seen[:, 1:] | (apart & (reach[:, 1:] > reach[:, :-1]))  # for columns 0 .. C - 2
    left_beyond = ~seen[:, :-1] | (apart & (reach[:, :-1] > reach[:, 1:]))  # for columns 1 .. C - 1
    edge = torch.zeros_like(seen[:, :1])
    cast = seen & (torch.cat([right_beyond, edge], 1) | torch.cat([edge, left_beyond], 1))
    at = at.to(points.device)
    behind = points[:, :, None] + (ray / reach[..., None].clamp(min=1e-4))[:, :, None] * at[None, None, :, None]
    return behind.flatten(1, 2), cast[..., None].expand(-1, -1, at.numel()).flatten(1, 2)


__all__ = ["CARVE_SLACK", "DepthShield", "EDGE_BEND", "EDGE_JUMP", "EDGE_SPAN", "EXTEND_SPACING", "FILL_JUMP", "FLOOR_SIGMAS", "FLOOR_SLACK", "ShieldConfig"]
