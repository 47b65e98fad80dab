"""The batched corridor env: N robots, each in its own world, stepped at once in torch tensors."""

from __future__ import annotations

import dataclasses
import os

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..checks import is_whole
from ..commands import LEFT, REST, RIGHT
from ..envs.corridor_env import START_DRAWS, EnvConfig, clearance_rows, no_start_error, route_end_line, start_probes
from ..sim import CameraConfig, RobotConfig, SimConfig
from ..teleop.expert import ExpertConfig
from ..worlds import RANDOM_WORLDS, World, world_specs
from ..worlds.generate import training_pool
from . import motion, progress
from .expert import expert_actions
from .pack import pack_worlds
from .render import DepthRaycaster

#: ``info["cause"]`` codes: index into this tuple ("" while the episode runs). The names are the
#: pybullet env's ``info["cause"]`` strings.
CAUSES = ("", "min_depth", "wall_contact", "obstacle_contact", "stuck", "no_progress", "time_limit", "reached_end")
RUNNING, MIN_DEPTH, WALL_CONTACT, OBSTACLE_CONTACT, STUCK, NO_PROGRESS, TIME_LIMIT, ROUTE_END = range(len(CAUSES))
#: Random starts are drawn this many at a time per robot, up to ``START_DRAWS`` (as the pybullet env).
_DRAWS_PER_ROUND = 16


class BatchedCorridorEnv(EnvBase):
    """N Turtlebots with depth cameras in corridor worlds, simulated together in torch.

    ## Description
    The same task, rules and observations as :class:`~torchrl_explore.envs.CorridorEnv` (the
    pybullet env, the reference), for N robots at once, on the CPU or a GPU. The depth camera is
    a 2.5D ray caster that reproduces pybullet's TinyRenderer frames pixel for pixel; motion is
    pybullet's measured per-command response; contact is the base circle against the walls and
    obstacles. Each robot (sub-env) has its own world and episode and resets on its own.

    ## Action Space
    ``Categorical(3)`` per robot, shape (N,): 0 turn left, 1 forward, 2 turn right.

    ## Observation Space
    | key                | shape         | unit / type | meaning                                        |
    |--------------------|---------------|-------------|------------------------------------------------|
    | depth              | (N, 120, 160) | metres      | planar depth, 57 x 44 degree view, clamped 4.5 |
    | ("info", "pose")   | (N, 3)        | m, m, rad   | x, y, yaw of the base                          |
    | ("info", "min_depth") | (N,)       | metres      | nearest reading of the frame                   |
    | ("info", "cause")  | (N,)          | int64       | index into :data:`CAUSES` (0 while running)    |
    | ("info", "distance") | (N,)        | metres      | driven this episode                            |
    | ("info", "progress") | (N,)        | metres      | along the route, signed                        |
    | ("info", "laps")   | (N,)          | int64       | completed laps of a loop route                 |
    | ("info", "route_s") | (N,)         | metres      | arc-length position on the route               |
    | ("info", "world")  | (N,)          | int64       | index into :attr:`world_names`                 |
    | ("info", "expert") | (N,)          | int64       | with ``expert=True``: the expert's command     |

    ## Rewards, Starting State, Episode End
    As the pybullet env (:class:`~torchrl_explore.envs.EnvConfig`): +1 per step or a progress
    reward (``progress``, ``bounded_progress``), less ``clearance_penalty`` near something in
    view and ``reversal_penalty`` for a turn the other way from the last, -50 and ``terminated``
    on ``min_depth``, ``wall_contact``, ``obstacle_contact``, ``stuck`` and ``no_progress``;
    ``terminated`` without it on ``reached_end`` (an open route driven to 90%, or to
    ``route_end_margin`` short of its end, with ``end_at_route_end``); ``truncated`` at
    ``max_episode_steps``; starts ``fixed``, ``jitter`` or ``route``. A reset tensordict may hold
    ``start_pose`` (N, 3) to place the robots being reset (only those named by ``"_reset"``, or
    all); given to this env itself (a ``TransformedEnv`` passes its base env only the reset keys).

    ## Arguments
    ```python
    from torchrl.envs import TransformedEnv
    from torchrl_explore.batched import BatchedCorridorEnv
    from torchrl_explore.transforms import make_perception_transform

    env = BatchedCorridorEnv("circular_corridor", num_envs=64)
    env = BatchedCorridorEnv(["complex_world", "my_world.json", "random"], num_envs=256, device="cuda",
                             start="route", reward="progress")
    env = TransformedEnv(BatchedCorridorEnv("complex_world", num_envs=16), make_perception_transform())
    ```
    ``world``: as the pybullet env's (a built-in name, a world file, a :class:`World`,
    ``"random"``, or a list of them, one drawn per episode of each robot). ``"random"`` draws from
    a pool of ``random_pool`` random worlds made with ``worlds/generate.py`` when the env is built
    (seeded by ``seed``, apart from the worlds of ``worlds generate --seed``: those stay unseen;
    a share ``open_routes`` of them open routes that end at a wall, a share ``corner_obstacles``
    with an obstacle just past a corner, a share ``tight_bends`` tight rings, a share
    ``obstacle_runs`` with a run of obstacles along a leg), a new one per episode.
    ``config`` / keyword :class:`EnvConfig` fields,
    ``camera`` as the pybullet env's. ``robot`` / ``sim`` must be the defaults unless
    ``response`` gives a command-response table measured for them
    (:func:`~torchrl_explore.batched.calibrate.measure_command_response`). ``expert=True`` adds
    the privileged expert teleoperator's command for each robot's pose to the info
    (:func:`~torchrl_explore.batched.expert.expert_actions`; an
    :class:`~torchrl_explore.teleop.ExpertConfig` instead of ``True`` sets its rule): labels for the trainer's
    expert-margin loss, which the pybullet env does not give.

    ``hard_worlds`` (0 to 1) is the share of pool episodes that start in a pool world whose last
    episode crashed (terminated by any rule), or that no episode has visited yet, instead of any
    pool world: the idea of prioritised level replay (Jiang et al., 2021), in its simplest form.
    A uniform pool gives the worlds a policy already drives as many episodes as those it crashes
    in; the rare hard ones (sharp corners, narrow corridors) get few. The flags are this env's
    own (a new env starts with every world unvisited; :meth:`get_state` holds them, so a resumed
    run's go on) and kept only while ``hard_worlds`` > 0; 0 draws uniformly.

    Raises:
        ValueError: ``num_envs`` < 1, a device that does not exist, ``hard_worlds`` outside
            [0, 1], or robot / sim settings without a measured ``response``.
        PackError: a world the batched backend cannot represent.
    """

    def __init__(
        self,
        world: str | os.PathLike | World | list = "straight_corridor",
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        config: EnvConfig | None = None,
        robot: RobotConfig = RobotConfig(),
        camera: CameraConfig = CameraConfig(),
        sim: SimConfig = SimConfig(),
        random_pool: int = 64,
        seed: int = 0,
        response=None,
        expert: bool | ExpertConfig = False,
        hard_worlds: float = 0.0,
        **overrides,
    ):
        if not is_whole(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        device = _check_device(device)
        config = dataclasses.replace(config or EnvConfig(), **overrides)
        if response is None and (robot != RobotConfig() or sim != SimConfig()):
            raise ValueError("the motion table (motion.COMMAND_RESPONSE) was measured for the default RobotConfig and "
                             "SimConfig; pass response=calibrate.measure_command_response(robot=..., sim=...)['mean']")
        if random_pool < 1:
            raise ValueError(f"random_pool must be >= 1, got {random_pool!r}")
        if not 0.0 <= hard_worlds <= 1.0:
            raise ValueError(f"hard_worlds is a share of episodes, from 0 to 1; got {hard_worlds!r}")
        choices = world_specs(world)
        if not choices:
            raise ValueError("BatchedCorridorEnv needs at least one world")
        fixed = [w for w in choices if not (isinstance(w, str) and w == RANDOM_WORLDS)]
        pool = (training_pool(seed, random_pool, config.open_routes, config.corner_obstacles, config.tight_bends,
                              config.obstacle_runs)
                if len(fixed) < len(choices) else [])
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.config, self.robot_config, self.camera_config, self.sim_config = config, robot, camera, sim
        self.worlds = fixed + pool
        self.world_names = [w.name for w in self.worlds]
        self.packed = pack_worlds(self.worlds, device)
        self._end_line = torch.tensor([route_end_line(length, self.config.route_end_margin)
                                       for length in self.packed.route_length.tolist()], device=device)
        # choice i -> its world's index, or -1: a random world of the pool
        it = iter(range(len(fixed)))
        self._choices = torch.tensor([-1 if isinstance(w, str) else next(it) for w in choices], device=device)
        self._pool = (len(fixed), len(pool))
        self._response = torch.as_tensor(motion.COMMAND_RESPONSE if response is None else response,
                                         dtype=torch.float32, device=device)
        self.raycaster = DepthRaycaster(camera, device)
        self.expert = ExpertConfig() if expert is True else expert or None  # the label rule, or None: no labels
        self.hard_worlds = float(hard_worlds)
        # per world: its last episode crashed, or none has run there yet (what hard_worlds draws;
        # kept only with hard_worlds > 0, off the step's path otherwise)
        self.crashed = torch.ones(len(self.worlds), dtype=torch.bool, device=device)
        self._rng = torch.Generator(device=device)
        self._rng.manual_seed(seed)
        self._make_specs(num_envs, len(self.worlds))
        self._state = self._empty_state(num_envs)
        self._pending_state: dict | None = None  # restore_on_next_reset's

    # -- specs and state ------------------------------------------------------------------------
    def _make_specs(self, n: int, worlds: int) -> None:
        cam, d = self.camera_config, self.device
        f32 = torch.float32

        def vector(*shape, dtype=f32):
            return Unbounded(shape=(n, *shape), dtype=dtype, device=d)

        self.observation_spec = Composite(
            depth=Bounded(0.0, cam.max_range, shape=(n, cam.height, cam.width), dtype=f32, device=d),
            info=Composite(
                pose=vector(3), min_depth=vector(), cause=Categorical(len(CAUSES), shape=(n,), device=d),
                distance=vector(), progress=vector(), laps=vector(dtype=torch.int64), route_s=vector(),
                world=Categorical(worlds, shape=(n,), device=d), shape=(n,), device=d,
                **({"expert": Categorical(3, shape=(n,), device=d)} if self.expert else {}),
            ),
            shape=(n,), device=d,
        )
        self.action_spec = Categorical(3, shape=(n,), device=d)
        self.reward_spec = Unbounded(shape=(n, 1), device=d)
        done = Categorical(2, shape=(n, 1), dtype=torch.bool, device=d)
        self.full_done_spec = Composite(done=done, terminated=done.clone(), truncated=done.clone(), shape=(n,), device=d)

    def _empty_state(self, n: int) -> dict:
        d, f32 = self.device, torch.float32
        zeros = lambda *s, dtype=f32: torch.zeros((n, *s), dtype=dtype, device=d)  # noqa: E731
        cam = self.camera_config
        return {
            "pose": zeros(3), "previous": torch.full((n,), REST, device=d), "world": zeros(dtype=torch.long),
            "steps": zeros(dtype=torch.long), "distance": zeros(), "progress": zeros(), "route_s": zeros(),
            "moves": zeros(self.config.stuck_steps + 1, 2), "moves_seen": zeros(dtype=torch.long),
            "ground_low": zeros(), "ground_high": zeros(), "since_new_ground": zeros(dtype=torch.long),
            "depth": zeros(cam.height, cam.width), "min_depth": zeros(), "cause": zeros(dtype=torch.long),
        }

    # -- EnvBase API ----------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed) if seed is not None else int(torch.seed() % 2**63))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        which = torch.arange(n, device=self.device) if mask is None else torch.nonzero(mask.reshape(n))[:, 0]
        if self._pending_state is not None and which.numel() == n:  # a collector built anew picks up a killed run
            self._restore(self._pending_state)
            self._pending_state, which = None, which[:0]
        st = self._state
        if which.numel():
            world = self._draw_worlds(which.numel())
            given = None if tensordict is None else tensordict.get("start_pose", None)
            pose = given.to(self.device, torch.float32)[which] if given is not None else self._draw_starts(world)
            depth = self._render(pose, world)
            zero = torch.zeros_like(which, dtype=torch.float32)
            values = {
                "world": world, "pose": pose, "route_s": progress.project(self.packed, world, pose[:, :2]),
                "previous": torch.full_like(which, REST), "steps": torch.zeros_like(which),
                "cause": torch.full_like(which, RUNNING), "distance": zero, "progress": zero, "ground_low": zero,
                "ground_high": zero, "since_new_ground": torch.zeros_like(which), "moves": pose[:, None, :2],
                "moves_seen": torch.ones_like(which), "depth": depth, "min_depth": depth.amin(dim=(1, 2)),
            }
            for key, value in values.items():  # out of place: the tensors handed out before stay as they were
                st[key] = st[key].index_put((which,), value.to(st[key].dtype).expand_as(st[key][which]))
        false = torch.zeros((n, 1), dtype=torch.bool, device=self.device)
        return TensorDict({"depth": st["depth"], "info": self._info(), "done": false, "terminated": false.clone(),
                           "truncated": false.clone()}, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(self.batch_size[0]).long()
        if bool(((action < 0) | (action > 2)).any()):
            raise ValueError(f"actions must be 0 (left), 1 (forward) or 2 (right), got {sorted(set(action.tolist()))}")
        return self._advance(self._move(action), action)

    # -- saving and resuming the running episodes -----------------------------------------------
    def get_state(self) -> dict:
        """Every robot's running episode, the pool's crash flags and the env's RNG: what a resumed
        run needs to go on bit for bit. Tensors on the CPU, so it fits a ``weights_only`` checkpoint."""
        return {"robots": {key: value.to("cpu", copy=True) for key, value in self._state.items()},
                "crashed": self.crashed.to("cpu", copy=True), "rng": self._rng.get_state(), "device": self.device.type}

    def restore_on_next_reset(self, state: dict) -> None:
        """Make the next reset of every robot (a collector's first) resume ``state`` (from
        :meth:`get_state`) instead of starting new episodes, as the pybullet env's method does.

        Raises:
            ValueError: ``state`` is of another number of robots, worlds or camera, or of an env
                on another kind of device (a CPU generator's state does not fit a GPU's).
        """
        if state["device"] != self.device.type:
            raise ValueError(f"the saved episodes are of an env on {state['device']}; this env is on {self.device.type}")
        robots, mine = state["robots"], self._empty_state(self.batch_size[0])
        wrong = [key for key in mine if key not in robots or robots[key].shape != mine[key].shape]
        if wrong or state["crashed"].shape != self.crashed.shape:
            raise ValueError(f"the saved episodes are of {robots['pose'].shape[0]} robots in "
                             f"{state['crashed'].numel()} worlds; this env has {self.batch_size[0]} in "
                             f"{self.crashed.numel()} (entries that differ: {wrong or ['crashed']})")
        self._pending_state = state

    def _restore(self, state: dict) -> None:
        self._state = {key: value.to(self.device) for key, value in state["robots"].items()}
        self.crashed = state["crashed"].to(self.device)
        self._rng.set_state(state["rng"])

    # -- one step: motion, then the rules -------------------------------------------------------
    def _move(self, action: torch.Tensor) -> torch.Tensor:
        """The poses (N, 3) after ``action``: the measured command response."""
        return motion.step_poses(self._state["pose"], self._state["previous"], action, self._response)

    def _advance(self, pose: torch.Tensor, action: torch.Tensor) -> TensorDictBase:
        """Move every robot to ``pose`` (N, 3) and apply the episode rules; the step's output."""
        st, c, r = self._state, self.config, self.robot_config
        world = st["world"]
        xy = pose[:, :2]
        depth = self._render(pose, world)
        min_depth = depth.amin(dim=(1, 2))
        st["steps"] = st["steps"] + 1
        st["distance"] = st["distance"] + torch.linalg.vector_norm(xy - st["pose"][:, :2], dim=-1)
        previous = st["previous"]
        reversed_turn = ((action == LEFT) & (previous == RIGHT)) | ((action == RIGHT) & (previous == LEFT))
        s = progress.project(self.packed, world, xy)
        step_progress = progress.advance(self.packed, world, st["route_s"], s)
        st["progress"] = st["progress"] + step_progress
        st["route_s"], st["pose"], st["previous"], st["depth"], st["min_depth"] = s, pose.clone(), action.clone(), depth, min_depth
        moves = torch.cat([st["moves"][:, 1:], xy[:, None]], 1)
        st["moves"], st["moves_seen"] = moves, (st["moves_seen"] + 1).clamp(max=moves.shape[1])
        self._count_new_ground()

        touch = motion.contact(self.packed, world, xy, r.base_radius)
        stuck = (st["moves_seen"] == moves.shape[1]) & (
            torch.linalg.vector_norm(moves[:, 0] - moves[:, -1], dim=-1) < c.stuck_distance)
        no_progress = (st["since_new_ground"] >= c.no_progress_steps) if c.no_progress_steps > 0 else torch.zeros_like(stuck)
        cause = torch.full_like(action, RUNNING)
        for code, hit in ((ROUTE_END, self._reached_end()), (NO_PROGRESS, no_progress), (STUCK, stuck),
                          (MIN_DEPTH, min_depth < c.min_depth), (OBSTACLE_CONTACT, touch == 2),
                          (WALL_CONTACT, touch == 1)):  # a later rule wins: contact first, as the pybullet env's
            cause = torch.where(hit, code, cause)
        terminated = cause != RUNNING
        crashed = terminated & (cause != ROUTE_END)
        truncated = ~terminated & (st["steps"] >= c.max_episode_steps)
        st["cause"] = torch.where(truncated, TIME_LIMIT, cause)
        if c.reward == "paper":
            step_reward = torch.full_like(min_depth, c.step_reward)
        else:
            steps_of_progress = step_progress / (r.linear_speed * self.sim_config.control_period)
            if c.reward == "bounded_progress":
                steps_of_progress = steps_of_progress.clamp(-1.0, 1.0)
            step_reward = c.step_reward * steps_of_progress
        if c.clearance_penalty > 0:
            near = depth[:, : clearance_rows(depth.shape[1])].amin(dim=(1, 2))
            inside = (c.clearance_depth - near) / (c.clearance_depth - c.min_depth)
            step_reward = step_reward - c.clearance_penalty * inside.clamp(0.0, 1.0)
        step_reward = step_reward - c.reversal_penalty * reversed_turn
        reward = torch.where(crashed, c.crash_reward, step_reward)
        if self.hard_worlds > 0:
            self._note_outcomes(world, crashed, terminated | truncated)
        return TensorDict({
            "depth": depth, "info": self._info(), "reward": reward[:, None],
            "done": (terminated | truncated)[:, None], "terminated": terminated[:, None], "truncated": truncated[:, None],
        }, batch_size=self.batch_size, device=self.device)

    def _reached_end(self) -> torch.Tensor:
        """Robots on an open route past its end line (``end_at_route_end``, ``route_end_margin``)."""
        st = self._state
        if not self.config.end_at_route_end:
            return torch.zeros_like(st["progress"], dtype=torch.bool)
        world = st["world"]
        return ~self.packed.loop[world] & (st["route_s"] >= self._end_line[world])

    def _note_outcomes(self, world: torch.Tensor, crashed: torch.Tensor, done: torch.Tensor) -> None:
        """Record, per world, whether the episode that ended there crashed (any crash among
        episodes that end in one world at the same step counts). Counts by world, without a
        boolean index, so a GPU step does not wait on the host."""
        def per_world(robots: torch.Tensor) -> torch.Tensor:
            return torch.zeros(len(self.crashed), device=self.device).index_add_(0, world, robots.float()) > 0

        self.crashed = torch.where(per_world(done), per_world(crashed), self.crashed)

    def _count_new_ground(self) -> None:
        """Grow the (lowest, highest) progress reached by ``no_progress_distance``, else count the step."""
        st, d = self._state, self.config.no_progress_distance
        up, down = st["progress"] >= st["ground_high"] + d, st["progress"] <= st["ground_low"] - d
        st["ground_high"] = torch.where(up, st["progress"], st["ground_high"])
        st["ground_low"] = torch.where(~up & down, st["progress"], st["ground_low"])
        st["since_new_ground"] = torch.where(up | down, 0, st["since_new_ground"] + 1)

    def _info(self) -> TensorDict:
        """The info entries, copies of the state (the caller may change what it is handed)."""
        st = self._state
        length, loop = self.packed.route_length[st["world"]], self.packed.loop[st["world"]]
        laps = torch.where(loop, torch.div(st["progress"].clamp(min=0), length, rounding_mode="floor"), 0).long()
        keys = ("pose", "min_depth", "cause", "distance", "progress", "route_s", "world")
        info = {"laps": laps, **{k: st[k].clone() for k in keys}}
        if self.expert:
            info["expert"] = expert_actions(self.packed, st["world"], st["pose"], st["route_s"], self.expert)
        return TensorDict(info, batch_size=self.batch_size, device=self.device)

    def _render(self, pose: torch.Tensor, world: torch.Tensor) -> torch.Tensor:
        return self.raycaster.render(pose, *self.packed.render_shapes(world))

    # -- episode starts -------------------------------------------------------------------------
    def _draw_worlds(self, m: int) -> torch.Tensor:
        """A world per starting episode: a uniform choice, a random choice from the pool (with
        ``hard_worlds``, that share of them among the pool worlds flagged :attr:`crashed`)."""
        choice = self._choices[self._randint(len(self._choices), m)]
        offset, size = self._pool
        pool = offset + self._randint(max(size, 1), m)
        if self.hard_worlds > 0 and size:
            flags = self.crashed[offset:offset + size].float()
            weights = flags if bool(flags.any()) else torch.ones_like(flags)
            hard = offset + torch.multinomial(weights, m, replacement=True, generator=self._rng)
            pool = torch.where(self._rand(m) < self.hard_worlds, hard, pool)
        return torch.where(choice >= 0, choice, pool)

    def _draw_starts(self, world: torch.Tensor) -> torch.Tensor:
        """Start poses (M, 3) by the config's start mode, away from walls and obstacles and not facing one."""
        c, p = self.config, self.packed
        m = world.numel()
        base_index = (self._rand(m) * p.start_count[world]).long().clamp(max=p.start_poses.shape[1] - 1)
        base = p.start_poses[world, base_index]
        if c.start == "fixed":
            return base
        out, pending = base.clone(), torch.ones(m, dtype=torch.bool, device=self.device)
        probe_at = torch.as_tensor(start_probes(c.start_ahead), dtype=base.dtype, device=self.device)
        k = _DRAWS_PER_ROUND
        for _ in range(-(-START_DRAWS // k)):
            idx = torch.nonzero(pending)[:, 0]
            w = world[idx]
            if c.start == "route":
                s = self._rand(idx.numel(), k) * p.route_length[w, None]
                cand = progress.point_at(p, w.repeat_interleave(k), s.flatten()).view(-1, k, 3)
            else:
                cand = base[idx, None].expand(-1, k, -1)
            noise = (self._rand(idx.numel(), k, 3) * 2 - 1) * torch.tensor(
                [c.jitter_xy, c.jitter_xy, c.jitter_yaw], device=self.device)
            cand = cand + noise
            heading = torch.stack([torch.cos(cand[..., 2]), torch.sin(cand[..., 2])], -1)  # (n, k, 2)
            probes = cand[..., None, :2] + probe_at[:, None] * heading[..., None, :]  # (n, k, S, 2)
            ok = (motion.clearance(p, w, probes.flatten(1, 2)).view(probes.shape[:3]).amin(-1)
                  >= c.start_clearance)
            first = torch.where(ok, torch.arange(k, device=self.device), k).amin(-1)
            found = first < k
            out[idx[found]] = cand[found, first[found]]
            pending[idx[found]] = False
            if not bool(pending.any()):
                return out
        names = sorted({self.world_names[i] for i in world[pending].tolist()})
        raise no_start_error(", ".join(names), c)

    def _rand(self, *shape) -> torch.Tensor:
        return torch.rand(shape, generator=self._rng, device=self.device)

    def _randint(self, high: int, m: int) -> torch.Tensor:
        return torch.randint(high, (m,), generator=self._rng, device=self.device)


def _check_device(device) -> torch.device:
    """The device, or one clear error if it does not exist on this machine."""
    try:
        d = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device {device!r} is not a torch device ({exc})") from None
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {str(device)!r} is not available: torch.cuda.is_available() is False on this machine")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise ValueError(f"device {str(device)!r} is not available: this machine has {torch.cuda.device_count()} "
                             "CUDA device(s)")
    elif d.type != "cpu":
        raise ValueError(f"device {str(device)!r}: the batched env runs on 'cpu' or 'cuda'")
    return d
