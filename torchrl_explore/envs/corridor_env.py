"""The gymnasium env: a Turtlebot exploring a corridor world from depth images (Tai & Liu 2016)."""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..commands import TURN_SIGN
from ..sim import CameraConfig, RobotConfig, SimConfig, Simulation
from ..worlds import RANDOM_WORLDS, Route, World, clearance, parse_world, world_specs
from ..worlds.generate import random_world

START_MODES = ("fixed", "jitter", "route")
REWARDS = ("paper", "progress", "bounded_progress")


@dataclass(frozen=True)
class EnvConfig:
    """Episode rules and start poses. Reward values are the paper's Table 2."""

    step_reward: float = 1.0
    """Reward of every move that does not end the episode."""
    crash_reward: float = -50.0
    """Reward of the move that ends the episode by a crash, by getting stuck or by making no progress."""
    reward: str = "paper"
    """"paper": ``step_reward`` for every move (Table 2). "progress": ``step_reward`` times the
    step's progress along the route over a straight step's length (1 for a full step along the
    corridor, about 0 for a turn across it, negative backwards): it pays for exploring, not for
    circling in place (the paper's future work). Progress is that of the robot's nearest route
    point, which at a bend jumps ahead inside it and stands still outside it: a whole bend pays
    every line the same, but the inner one in fewer steps and in one burst (single steps of up to 7).
    "bounded_progress": the progress reward with each step's progress clipped to one straight
    step either way, so that no step pays more than a move along a straight corridor: the burst
    is cut to one step's pay, and cutting inside a bend pays less than driving round it."""
    min_depth: float = 0.6
    """An episode ends when the nearest depth reading drops below this, metres (paper: 0.6 m)."""
    clearance_penalty: float = 0.0
    """Taken from the reward of every move that does not end the episode, in full at ``min_depth``
    and in proportion above it, to nothing at ``clearance_depth``, by the nearest reading at or
    above the camera's height (:func:`clearance_reading`): the -50 comes only at 0.6 m, by when
    an obstacle that came into view late is often past avoiding, and this tells the learner
    earlier that the robot is closing on something. 0 = off (the paper's rules)."""
    clearance_depth: float = 1.0
    """Metres; see ``clearance_penalty``. Above ``min_depth``."""
    reversal_penalty: float = 0.0
    """Taken from the reward of every move that does not crash and turns the other way from the
    move before (a left turn just after a right one, or a right just after a left): a robot that
    wavers between the two turns where it must keep turning one way (a sharp corner, the gap past
    an obstacle) goes on nearly straight, and the progress reward, which pays a weave as much as a
    straight line, never tells it so. The control network must read its last command
    (``DQNConfig.last_action``) to know what a move will cost. 0 = off (the paper's rules)."""
    stuck_steps: int = 4
    """The robot is stuck when it moved less than ``stuck_distance`` over this many steps."""
    stuck_distance: float = 0.02
    """Metres; see ``stuck_steps``."""
    no_progress_steps: int = 0
    """End the episode (``crash_reward``, terminated, cause ``"no_progress"``) once this many steps
    in a row have added no new ``no_progress_distance`` of route progress, either way round:
    a robot circling in a corridor wide enough for it moves, so ``stuck`` never fires, but it
    explores nothing. 0 = off (the paper's rules)."""
    no_progress_distance: float = 0.25
    """Metres of route progress beyond the furthest reached so far (two straight steps) that count
    as new ground; see ``no_progress_steps``."""
    max_episode_steps: int = 1000
    """Episodes are truncated (not terminated: a time limit bootstraps) after this many steps."""
    start: str = "fixed"
    """"fixed": one of the world's start poses; "jitter": that pose plus uniform noise;
    "route": a random point of the route, heading along it, plus the jitter noise."""
    jitter_xy: float = 0.15
    """Half-width of the uniform position noise of "jitter" / "route" starts, metres."""
    jitter_yaw: float = 0.25
    """Half-width of the uniform heading noise of "jitter" / "route" starts, radians."""
    start_clearance: float = 0.45
    """Random starts closer than this to a wall or obstacle are drawn again, metres."""
    start_ahead: float = 0.6
    """Random starts also keep ``start_clearance`` along their heading for this many metres, or
    are drawn again: every command drives on (0.125 m a step, turning at most 17 degrees), so a
    robot put down facing a wall nearer than about a metre meets it within ``min_depth`` whatever
    it does, and its episode tests no policy. 0: only the start point counts."""
    end_at_route_end: bool = False
    """On an open route (a world whose route is not a loop), end the episode once the robot
    stands past :data:`REACHED_END` of the route's length (its arc-length position ``route_s``, so
    that a route start part-way along has only the rest to drive): terminated, cause
    ``"reached_end"``, the step's own reward and no ``crash_reward``. Off, a dead end's episode
    ends at its end wall by the min-depth rule (-50) like any crash, so nothing in the rewards
    tells driving to the end from turning into the side wall short of it. Off by default (the
    paper's rules)."""
    route_end_margin: float | None = None
    """With ``end_at_route_end``: end the episode once the robot is within this many metres of
    the route's end instead of past :data:`REACHED_END` of its length, and never before that (the
    goal :func:`~torchrl_explore.control.evaluate` counts). On a long route, 90% of it is metres
    short of the end wall, so an episode that ends there never shows the last approach to a dead
    end that a short one (the straight corridor) needs for its goal. None: at
    :data:`REACHED_END` of the route."""
    open_routes: float = 0.0
    """Share of the random worlds (world ``"random"``) cut into an open route that ends at a wall
    (``worlds generate --open-end``): rings alone have no end, so a policy trained on them turns
    at every wall ahead as if at a corner, short of a dead end's end."""
    corner_obstacles: float = 0.0
    """Share of the random worlds given one more obstacle just past a corner, in view as the
    robot comes round it (``worlds generate --corner-obstacle``), where the generator's own
    obstacles never stand."""
    tight_bends: float = 0.0
    """Share of the random worlds drawn as tight rings (``worlds generate --tight-bends``): many
    corners on short legs, and steps whose second corner turns the other way before it is in view
    (as in a cross-shaped ring), which the usual rings never hold."""
    obstacle_runs: float = 0.0
    """Share of the random worlds given a run of two or three obstacles along a leg, 2.2-3 m apart,
    the route passing them on alternate sides (``worlds generate --obstacle-run``): a slalom, as
    on the obstacle world's legs, where the generator's own obstacles are never two in a row."""

    def __post_init__(self):
        if self.reward not in REWARDS:
            raise ValueError(f"EnvConfig.reward must be one of {REWARDS}, got {self.reward!r}")
        if self.start not in START_MODES:
            raise ValueError(f"EnvConfig.start must be one of {START_MODES}, got {self.start!r}")
        if not self.start_clearance >= 0 or not self.start_ahead >= 0:
            raise ValueError(f"EnvConfig.start_clearance and start_ahead are metres, >= 0; got "
                             f"{self.start_clearance!r} and {self.start_ahead!r}")
        if self.max_episode_steps < 1 or self.stuck_steps < 1:
            raise ValueError("EnvConfig.max_episode_steps and stuck_steps must be >= 1")
        for name in ("open_routes", "corner_obstacles", "tight_bends", "obstacle_runs"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"EnvConfig.{name} is a share of worlds, from 0 to 1; got {getattr(self, name)!r}")
        if self.route_end_margin is not None and not self.route_end_margin >= 0:
            raise ValueError(f"EnvConfig.route_end_margin is metres short of the route's end, >= 0 or None; "
                             f"got {self.route_end_margin!r}")
        if self.route_end_margin is not None and not self.end_at_route_end:
            raise ValueError("EnvConfig.route_end_margin moves the end of end_at_route_end: set end_at_route_end=True "
                             "with it")
        if not self.clearance_penalty >= 0 or not self.clearance_depth > self.min_depth:
            raise ValueError(f"EnvConfig.clearance_penalty must be >= 0 and clearance_depth above min_depth "
                             f"({self.min_depth} m), got {self.clearance_penalty!r} and {self.clearance_depth!r}")
        if not self.reversal_penalty >= 0:
            raise ValueError(f"EnvConfig.reversal_penalty must be >= 0, got {self.reversal_penalty!r}")
        if self.no_progress_steps < 0 or self.no_progress_distance <= 0:
            raise ValueError(f"EnvConfig.no_progress_steps must be >= 0 and no_progress_distance > 0, got "
                             f"{self.no_progress_steps} and {self.no_progress_distance}")


REACHED_END = 0.9
"""An open (non-loop) route counts as driven to its end from this fraction of its length on: the
robot must stop 0.6 m short of the end wall, so the last metres are out of reach by design."""


START_AHEAD_SPACING = 0.1
"""Metres between the points along a random start's heading that keep ``start_clearance``."""


START_DRAWS = 1000
"""Random starts drawn before a world counts as having no room for one (:func:`no_start_error`)."""


def no_start_error(where: str, config: EnvConfig) -> RuntimeError:
    """The error of a world (``where``) where :data:`START_DRAWS` random starts all broke the start rule."""
    return RuntimeError(f"{where}: no random start with {config.start_clearance} m clearance "
                        f"(and {config.start_ahead} m ahead) in {START_DRAWS} draws")


def start_probes(ahead: float) -> np.ndarray:
    """Distances (m) along a random start's heading that must keep ``start_clearance``
    (``EnvConfig.start_ahead``): the start itself, then every :data:`START_AHEAD_SPACING` or
    less up to ``ahead``."""
    return np.linspace(0.0, ahead, math.ceil(ahead / START_AHEAD_SPACING) + 1)


def route_end_line(length: float, margin: float | None) -> float:
    """Where ``end_at_route_end`` ends an open route of ``length`` metres, in arc length: past
    :data:`REACHED_END` of it, or with ``margin`` (``route_end_margin``), that many metres short of
    its end but never before :data:`REACHED_END`."""
    goal = REACHED_END * length
    return goal if margin is None else max(goal, length - margin)


def clearance_rows(height: int) -> int:
    """How many of a frame's top rows :attr:`EnvConfig.clearance_penalty` reads: those at and
    above the level camera's height, down to the first row below its centre. The floor, 0.3 m
    below the camera, is 0.74 m away in every frame's bottom row (the edge of the 44-degree
    vertical view), nearer than any useful clearance; these rows would meet it only 80 m away,
    beyond the 4.5 m range, while every wall or obstacle (0.3 m high or more) reaches into them."""
    return height // 2 + 1


def clearance_reading(depth: np.ndarray) -> float:
    """The nearest reading of the rows :func:`clearance_rows` keeps (NaN if they have none)."""
    return nearest_reading(depth[: clearance_rows(depth.shape[0])])


def nearest_reading(depth: np.ndarray) -> float:
    """The smallest depth reading of a frame, pixels without one (NaN) left out; NaN if it has none.

    A plain ``depth.min()`` is NaN as soon as one pixel is, and ``NaN < 0.6`` is False: one bad
    pixel would switch the min-depth rule off.
    """
    return float(np.fmin.reduce(depth, axis=None))


class CorridorEnv(gym.Env):
    """A Turtlebot 2 with a Kinect-like depth camera in a corridor world, simulated in pybullet.

    ## Description
    The robot moves at a constant forward speed; each step, one of three commands sets its turn
    rate for one control period (0.5 s). It should explore the corridor as long as it can
    without crashing, as in Tai & Liu, "Mobile robots exploration through CNN-based reinforcement
    learning" (2016).

    ## Action Space
    ``Discrete(3)``: 0 turn left (+0.6 rad/s), 1 forward, 2 turn right (-0.6 rad/s); every
    command moves forward at 0.25 m/s (see :class:`~torchrl_explore.sim.RobotConfig`).

    ## Observation Space
    ``Dict(depth=Box(0, 4.5, (120, 160), float32))``

    | key     | shape      | unit   | meaning                                                     |
    |---------|------------|--------|-------------------------------------------------------------|
    | depth   | (120, 160) | metres | planar depth, 57 x 44 degree field of view, far clamped 4.5  |

    ## Rewards
    +1 for every step; -50 for the step that ends the episode by a crash or by getting stuck
    (paper, Table 2), or by making no progress (``no_progress_steps``). ``reward="progress"`` pays the step's progress along the route instead
    (1 for a full straight step along it), keeping the -50; ``reward="bounded_progress"`` the same,
    each step's pay clipped to at most one straight step's either way. ``clearance_penalty=P``
    takes up to P from a move that ends nearer than ``clearance_depth`` to something in view,
    ``reversal_penalty=P`` takes P from a turn the other way from the move before.

    ## Starting State
    ``start="fixed"``: one of the world's ``start_poses`` (drawn with the env's RNG when there
    are several); ``"jitter"``: that pose plus uniform noise (±0.15 m, ±0.25 rad); ``"route"``:
    a uniformly random point of the route, heading along it, plus the same noise. Random starts
    nearer than 0.45 m to a wall or obstacle, or facing one (nearer than that to any point 0.6 m
    ahead), are drawn again.

    ## Episode End
    Termination (reward -50): the minimum depth reading is below 0.6 m, pixels without a reading
    (NaN) left out, or the frame has no reading at all (cause ``"min_depth"``);
    the base touches a wall (``"wall_contact"``) or an obstacle (``"obstacle_contact"``); the
    robot moved less than 0.02 m over 4 steps (``"stuck"``); with ``no_progress_steps=K``, K steps
    in a row without 0.25 m of route progress beyond the furthest reached (``"no_progress"``, off
    by default). With ``end_at_route_end``, an open route's episode also ends, without the -50,
    once the robot is past 90% of the route (``"reached_end"``; with ``route_end_margin=M``, once
    it is M metres short of the route's end, never before 90%).
    Truncation: ``max_episode_steps`` (1000) steps (cause ``"time_limit"``); it bootstraps.

    ## Info
    ``pose`` (x, y, yaw), ``min_depth`` (m, the nearest valid reading; NaN if none), ``cause``
    (None while running), ``distance``
    (metres driven this episode), ``progress`` (metres along the route, signed), ``laps``
    (completed laps of a loop route), ``route_s`` (arc-length position on the route).

    ## Arguments
    ```python
    import gymnasium as gym
    import torchrl_explore  # registers the ids
    env = gym.make("torchrl_explore/CircularCorridor-v0")
    env = gym.make("torchrl_explore/Corridor-v0", world="my_world.json", start="route")
    env = gym.make("torchrl_explore/StraightCorridor-v0", render_mode="rgb_array")
    ```
    ``world``: a built-in name, a world file path, ``"random"`` (a new random ring corridor at
    every reset, drawn with the env's RNG: either direction, right- and left-hand corners of 60-150
    degrees, 1.4-2.6 m wide, dead-end side corridors, obstacles leaving gaps of at least 0.9 m; see
    :mod:`torchrl_explore.worlds.generate`; ``torchrl_explore/RandomCorridors-v0``), or a list of these, one
    drawn per episode. ``config`` / ``robot`` / ``camera`` /
    ``sim``: the dataclasses, or pass :class:`EnvConfig` fields directly as keywords
    (``max_episode_steps=500``, ``start="jitter"``).

    ## Version History
    * v0: first version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 2}

    def __init__(
        self,
        world: str | os.PathLike | World | list = "straight_corridor",
        config: EnvConfig | None = None,
        robot: RobotConfig = RobotConfig(),
        camera: CameraConfig = CameraConfig(),
        sim: SimConfig = SimConfig(),
        render_mode: str | None = None,
        **overrides,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if render_mode == "human" and not os.environ.get("DISPLAY"):
            raise RuntimeError("render_mode='human' opens pybullet's GUI and needs a display (DISPLAY is not set); "
                               "use render_mode='rgb_array' for a top-down picture")
        config = config or EnvConfig()
        if overrides:
            known = EnvConfig.__dataclass_fields__
            unknown = sorted(set(overrides) - set(known))
            if unknown:
                # Python's own wording: TorchRL's GymEnv retries without 'frameskip' on exactly this.
                raise TypeError(f"CorridorEnv.__init__() got an unexpected keyword argument {unknown[0]!r} "
                                f"(EnvConfig fields: {', '.join(sorted(known))})")
            config = EnvConfig(**(asdict(config) | overrides))
        # A list of worlds: one is drawn per episode; RANDOM_WORLDS: a new random corridor
        # (worlds/generate.py) at every reset.
        self._world_choices = world_specs(world)
        if not self._world_choices:
            raise ValueError("CorridorEnv needs at least one world")
        self.varying_world = len(self._world_choices) > 1 or RANDOM_WORLDS in self._world_choices
        self._sim_args = (robot, camera, sim, render_mode == "human")
        self.config = config
        self.render_mode = render_mode
        self.robot_config = robot
        self._renderer = None
        self._episode = _Episode.empty()
        self._pending_state: dict | None = None
        self.sim: Simulation | None = None
        first = self._world_choices[0]
        self._set_world(random_world(np.random.default_rng(0)) if first == RANDOM_WORLDS else first)
        self.action_space = spaces.Discrete(3)
        self.observation_space = spaces.Dict(
            {"depth": spaces.Box(0.0, camera.max_range, (camera.height, camera.width), np.float32)}
        )

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options={"pose": (x, y, yaw)}`` overrides the start pose, and
        ``options={"route_fraction": f, "yaw_offset": d}`` starts at fraction ``f`` of the route's
        length, heading along it plus ``d`` radians: of the world this reset draws, where the world
        varies (a pose would belong to the previous one).

        After :meth:`restore_on_next_reset`, the next reset instead resumes the saved episode
        where it was (the way a collector built anew picks up a killed run).
        """
        if self._pending_state is not None:
            state, self._pending_state = self._pending_state, None
            return self._restore(state)
        super().reset(seed=seed)
        if self.varying_world:
            choice = self._world_choices[int(self.np_random.integers(len(self._world_choices)))]
            self._set_world(self._random_world() if choice == RANDOM_WORLDS else choice)
        options = options or {}
        if "route_fraction" in options:
            x, y, yaw = self.route.point_at(float(options["route_fraction"]) * self.route.length)
            pose = (x, y, yaw + float(options.get("yaw_offset", 0.0)))
        else:
            pose = tuple(options.get("pose") or self._draw_start())
        self.sim.reset(*pose)
        s = self.route.project(pose[:2]).s
        self._episode = _Episode(start=pose, route_s=s, moves=deque([pose[:2]], maxlen=self.config.stuck_steps + 1))
        self._episode.trail.append(pose[:2])
        depth = self.sim.depth()
        return {"depth": depth}, self._info(pose, depth, None)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (left), 1 (forward) or 2 (right), got {action!r}")
        ep = self._episode
        r = self.robot_config
        reversed_turn = ep.command[1] * TURN_SIGN[int(action)] < 0
        ep.command = (r.linear_speed, TURN_SIGN[int(action)] * r.angular_speed)
        self.sim.step(*ep.command)
        pose = self.sim.pose()
        depth = self.sim.depth()
        ep.steps += 1
        ep.distance += math.dist(pose[:2], ep.trail[-1])
        ep.trail.append(pose[:2])
        ep.moves.append(pose[:2])
        s = self.route.project(pose[:2]).s
        advance = self.route.advance(ep.route_s, s)
        ep.progress += advance
        ep.route_s = s
        ep.count_new_ground(self.config.no_progress_distance)

        cause = self._crash_cause(depth)
        crashed = cause is not None
        if not crashed and self._reached_end():
            cause = "reached_end"
        terminated = cause is not None
        truncated = not terminated and ep.steps >= self.config.max_episode_steps
        if truncated:
            cause = "time_limit"
        if crashed:
            reward = self.config.crash_reward
        elif self.config.reward == "paper":
            reward = self.config.step_reward
        else:
            steps_of_progress = advance / (r.linear_speed * self.sim.sim_config.control_period)
            if self.config.reward == "bounded_progress":
                steps_of_progress = min(max(steps_of_progress, -1.0), 1.0)
            reward = self.config.step_reward * steps_of_progress
        c = self.config
        if not crashed and c.clearance_penalty > 0:
            inside = (c.clearance_depth - clearance_reading(depth)) / (c.clearance_depth - c.min_depth)
            if inside > 0:  # False for NaN: rows without a reading cost nothing
                reward -= c.clearance_penalty * min(inside, 1.0)
        if not crashed and reversed_turn:
            reward -= c.reversal_penalty
        return {"depth": depth}, reward, terminated, truncated, self._info(pose, depth, cause)

    def render(self):
        if self.render_mode != "rgb_array":
            return None  # "human": pybullet's GUI window draws itself
        if self._renderer is None:
            from .render import TopDownRenderer

            self._renderer = TopDownRenderer(self.world, self.sim.camera)
        return self._renderer.draw(self.sim.pose(), self._episode.trail)

    def close(self):
        self.sim.close()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- saving and resuming a running episode ---------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to continue this episode bit for bit in another process.

        Physics (pybullet's saveBullet file as ``bytes``), the last command, the episode's
        book-keeping and the env's RNG state: plain types only, so it fits a ``weights_only``
        checkpoint.
        """
        ep = self._episode
        return {
            "physics": self.sim.snapshot(),
            "command": list(ep.command),
            "episode": {"start": list(ep.start), "route_s": ep.route_s, "moves": [list(m) for m in ep.moves],
                        "steps": ep.steps, "distance": ep.distance, "progress": ep.progress,
                        "ground": list(ep.ground), "since_new_ground": ep.since_new_ground,
                        "trail": [list(t) for t in ep.trail]},
            "np_random": self.np_random.bit_generator.state,
            "world": self.world.to_dict() if self.varying_world else None,
        }

    def restore_on_next_reset(self, state: dict) -> None:
        """Make the next :meth:`reset` resume ``state`` (from :meth:`get_state`) instead of starting anew."""
        self._pending_state = state

    def _restore(self, state: dict):
        if state.get("world") is not None:
            self._set_world(parse_world(state["world"], source="<saved episode>"))
        e = state["episode"]
        self.sim.restore(bytes(state["physics"]), *state["command"])
        self._episode = _Episode(
            start=tuple(e["start"]), route_s=e["route_s"],
            moves=deque((tuple(m) for m in e["moves"]), maxlen=self.config.stuck_steps + 1),
            steps=e["steps"], distance=e["distance"], progress=e["progress"],
            ground=tuple(e.get("ground", (0.0, 0.0))), since_new_ground=e.get("since_new_ground", 0),
            trail=[tuple(t) for t in e["trail"]], command=tuple(state["command"]),
        )
        self.np_random.bit_generator.state = state["np_random"]
        pose = self.sim.pose()
        depth = self.sim.depth()
        return {"depth": depth}, self._info(pose, depth, None)

    # -- internals -------------------------------------------------------------------------------
    def _random_world(self) -> World:
        """A new random world: a tight ring for a share ``tight_bends`` of them, with an obstacle
        past a corner for a share ``corner_obstacles``, a run of obstacles for a share
        ``obstacle_runs`` and cut into an open route for a share ``open_routes`` (no draw for any at
        0, so a seed gives the same worlds as before the options existed)."""
        rng = self.np_random

        def draw(share: float) -> bool:
            return share > 0 and bool(rng.random() < share)

        near, cut = draw(self.config.corner_obstacles), draw(self.config.open_routes)
        tight, run = draw(self.config.tight_bends), draw(self.config.obstacle_runs)
        return random_world(rng, open_end=cut, corner_obstacle=near, tight=tight, obstacle_run=run)

    def _set_world(self, world: World) -> None:
        """Build ``world``'s simulation (replacing the current one, unless it is that world)."""
        if self.sim is not None and world is self.world:
            return
        if self.sim is not None:
            self.sim.close()
        robot, camera, sim, gui = self._sim_args
        self.world = world
        self.route = Route.of(world)
        self.sim = Simulation(world, robot, camera, sim, gui=gui)
        if self._renderer is not None:  # the map changed
            self._renderer.close()
            self._renderer = None

    def _crash_cause(self, depth: np.ndarray) -> str | None:
        contact = self.sim.contact()
        if contact is not None:
            return f"{contact.kind}_contact"
        if not nearest_reading(depth) >= self.config.min_depth:  # NaN (no reading at all) counts as too near
            return "min_depth"
        moves = self._episode.moves
        if len(moves) == moves.maxlen and math.dist(moves[0], moves[-1]) < self.config.stuck_distance:
            return "stuck"
        if 0 < self.config.no_progress_steps <= self._episode.since_new_ground:
            return "no_progress"
        return None

    def _reached_end(self) -> bool:
        return (self.config.end_at_route_end and not self.world.loop
                and self._episode.route_s >= route_end_line(self.route.length, self.config.route_end_margin))

    def _draw_start(self) -> tuple[float, float, float]:
        c, rng, world = self.config, self.np_random, self.world
        base = world.start_poses[int(rng.integers(len(world.start_poses)))]
        if c.start == "fixed":
            return base
        for _ in range(START_DRAWS):
            if c.start == "route":
                x, y, yaw = self.route.point_at(float(rng.uniform(0, self.route.length)))
            else:
                x, y, yaw = base
            x, y = x + rng.uniform(-c.jitter_xy, c.jitter_xy), y + rng.uniform(-c.jitter_xy, c.jitter_xy)
            yaw = yaw + rng.uniform(-c.jitter_yaw, c.jitter_yaw)
            if all(clearance(world, (x + d * math.cos(yaw), y + d * math.sin(yaw))) >= c.start_clearance
                   for d in start_probes(c.start_ahead)):
                return float(x), float(y), float(yaw)
        raise no_start_error(world.source, c)

    def _info(self, pose, depth: np.ndarray, cause: str | None) -> dict:
        ep = self._episode
        laps = int(max(ep.progress, 0.0) // self.route.length) if self.world.loop else 0
        return {
            "pose": np.asarray(pose, dtype=np.float64),
            "min_depth": nearest_reading(depth),
            "cause": cause,
            "distance": ep.distance,
            "progress": ep.progress,
            "laps": laps,
            "route_s": ep.route_s,
        }


@dataclass
class _Episode:
    """Book-keeping of the running episode."""

    start: tuple[float, float, float]
    route_s: float
    moves: deque
    steps: int = 0
    distance: float = 0.0
    progress: float = 0.0
    ground: tuple[float, float] = (0.0, 0.0)  #: (lowest, highest) route progress counted as new ground
    since_new_ground: int = 0  #: steps since ``ground`` last grew
    trail: list = field(default_factory=list)
    command: tuple[float, float] = (0.0, 0.0)  #: (linear, angular) of the last step

    def count_new_ground(self, distance: float) -> None:
        """Grow ``ground`` where the progress passed either end of it by ``distance``, else count the step."""
        low, high = self.ground
        if self.progress >= high + distance:
            self.ground = (low, self.progress)
        elif self.progress <= low - distance:
            self.ground = (self.progress, high)
        else:
            self.since_new_ground += 1
            return
        self.since_new_ground = 0

    @classmethod
    def empty(cls) -> "_Episode":
        return cls((0.0, 0.0, 0.0), 0.0, deque(maxlen=1))
