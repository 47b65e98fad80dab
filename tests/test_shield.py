"""The depth-memory safety shield: its memory is where the walls are, it keeps robots off what
they saw, it passes the network's command where that is clear, and policy files, ``evaluate`` and
``drive`` carry it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_explore.batched import motion
from torchrl_explore.batched.env import BatchedCorridorEnv
from torchrl_explore.commands import FORWARD, REST, RIGHT
from torchrl_explore.control.shield import DepthShield, ShieldConfig

#: A network that always prefers forward, then right: it crashes at the first bend unshielded.
FORWARD_FIRST = (0.0, 1.0, 0.5)


def _world_points(shield: DepthShield, pose: torch.Tensor):
    """The shield's remembered points (N, P, 2) in world coordinates, by each robot's true pose."""
    n = shield._points.shape[0]
    points, valid = shield._points.reshape(n, -1, 2), shield._valid.reshape(n, -1)
    cos, sin = torch.cos(pose[:, 2:]), torch.sin(pose[:, 2:])
    x = pose[:, :1] + cos * points[..., 0] - sin * points[..., 1]
    y = pose[:, 1:2] + sin * points[..., 0] + cos * points[..., 1]
    return torch.stack([x, y], -1), valid


@pytest.mark.parametrize("extend, shadow, within, share, noisy", [
    (0.0, 0.0, 0.02, 0.99, False), (0.5, 0.0, 0.02, 0.9, False), (0.5, 0.3, 0.02, 0.8, False),
    (0.0, 0.0, 0.10, 0.99, True)])
def test_remembered_points_lie_on_the_walls_and_obstacles_after_driving(extend, shadow, within, share, noisy):
    """Dead reckoning and camera geometry together: 16 steps on, every remembered point (the
    frames' nearest obstacle per column, moved by the commands since, and filled in between
    neighbouring columns; surfaces followed past the view's edges and the shadows behind near
    readings: guesses, wrong past a wall's end and in open floor) is within 2 cm of a wall or obstacle of
    complex_world (robots driven by random Q-values through the shield, so that most stay in
    their episode). Fails with a mirrored column, a missing camera offset or a wrong turn
    direction in the memory's update. Through the Kinect noise model, within 10 cm (the noise
    itself, sigma up to 2.6 cm at 4 m): fails with a floor margin that does not grow with range,
    where the far floor's noise reads as obstacles (a fixed 2 cm: 77% of the points)."""
    from torchrl_explore.perception.depth_noise import KinectNoise

    torch.manual_seed(0)
    env = BatchedCorridorEnv("complex_world", num_envs=6, seed=1, start="route", max_episode_steps=100)
    shield = DepthShield(ShieldConfig(extend=extend, shadow=shadow))
    noise = torch.Generator().manual_seed(3)
    see = (lambda depth: KinectNoise().corrupt(depth, noise)) if noisy else (lambda depth: depth)
    td, last = env.reset(), torch.full((6,), REST)
    alive = torch.ones(6, dtype=torch.bool)
    preferences = torch.randn(16, 6, 3, generator=torch.Generator().manual_seed(2))  # a network's whims
    for q in preferences:
        td["action"] = last = shield(see(td["depth"]), q, last)
        td = env.step(td)["next"]
        alive &= ~td["done"][:, 0]
    shield(see(td["depth"]), torch.zeros(6, 3), last)  # remember the last frame too
    assert int(alive.sum()) >= 3
    points, valid = _world_points(shield, td["info", "pose"])
    world = torch.zeros(6, dtype=torch.long)
    gap = motion.clearance(env.packed, world, points).abs()
    kept = valid & alive[:, None]
    assert int(kept.sum()) > 1000
    assert float((gap[kept] < within).float().mean()) > share


def _drive(world, config, steps=150, n=8, seed=0):
    """Steps each of ``n`` robots lasted with the :data:`FORWARD_FIRST` network, shielded by
    ``config`` (None: not)."""
    env = BatchedCorridorEnv(world, num_envs=n, seed=seed, start="jitter", max_episode_steps=steps)
    shield = DepthShield(config) if config is not None else None
    td, last = env.reset(), torch.full((n,), REST)
    q = torch.tensor(FORWARD_FIRST).expand(n, 3)
    alive, lasted = torch.ones(n, dtype=torch.bool), torch.zeros(n)
    for _ in range(steps):
        action = shield(td["depth"], q, last) if shield is not None else q.argmax(-1)
        td["action"] = last = action
        td = env.step(td)["next"]
        lasted += alive.float()
        alive &= ~td["done"][:, 0]
        if not alive.any():
            break
    return lasted


def test_the_shield_keeps_a_forward_only_network_off_the_walls_and_its_memory_is_what_does_it():
    """In the circular corridor a network that always says forward crashes within 25 steps; the
    shield makes it follow the ring, and remembering 16 frames lasts longer than only the last."""
    bare = _drive("circular_corridor", None)
    last_frame = _drive("circular_corridor", ShieldConfig(memory=1), steps=300)
    shielded = _drive("circular_corridor", ShieldConfig(), steps=300)
    assert float(bare.max()) <= 25
    assert float(shielded.mean()) > 3 * float(bare.mean())
    assert float(shielded.mean()) > 1.5 * float(last_frame.mean())


def test_where_the_view_is_clear_the_network_s_command_goes_out():
    """An empty view (nothing nearer than the floor): every command is allowed, so each robot's
    command is its Q-values' argmax, whatever they are, and nothing counts as overridden; holes in
    the frame (0, a Kinect's no-reading, or NaN; a tenth of the pixels) are no obstacle."""
    from torchrl_explore.batched.render import row_background
    from torchrl_explore.sim.config import CameraConfig

    empty = row_background(CameraConfig())[None, :, None].expand(5, -1, 160).clone()
    holes = torch.rand(empty.shape, generator=torch.Generator().manual_seed(1)) < 0.1
    with_holes = [empty.masked_fill(holes, 0.0), empty.masked_fill(holes, math.nan)]
    shield = DepthShield()
    q = torch.randn(5, 3, generator=torch.Generator().manual_seed(0))
    for frame in (empty, *with_holes):
        for last in (torch.full((5,), REST), q.argmax(-1)):
            assert torch.equal(shield(frame, q, last), q.argmax(-1))
    assert shield.overrides == 0 and shield.decisions == 30


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The 2-D cross product of vectors (..., 2): 0 where they are parallel."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@pytest.mark.parametrize("jump, filled, shadowed", [(0.28, 5, 0), (0.42, 8, 0), (0.6, 0, 6), (math.inf, 0, 6)])
def test_neighbouring_readings_are_one_surface_and_a_near_one_casts_a_shadow(jump, filled, shadowed):
    """The view's left half reads a wall at 1 m, its right half one ``jump`` further (inf: no
    wall, only floor). ``fill``: between the two middle columns' points, where they are under
    0.5 m apart (the near wall's edge and its shadow: no way through that narrow), a point every
    5 cm on the line between them. ``shadow``: where they are further apart, or the far column
    sees nothing, a point every 5 cm behind the near one along its ray, 0.3 m on; none behind the
    far one. With ``fill`` off and ``shadow`` 0, neither."""
    from torchrl_explore.batched.render import row_background
    from torchrl_explore.control.shield import EXTEND_SPACING
    from torchrl_explore.sim.config import CameraConfig

    frame = torch.full((1, 120, 160), 1.0)
    frame[..., 80:] = 1.0 + jump if math.isfinite(jump) else row_background(CameraConfig())[:, None]
    for config, want in ((ShieldConfig(extend=0.0), (filled, shadowed)),
                         (ShieldConfig(extend=0.0, fill=False, shadow=0.0), (0, 0))):
        shield = DepthShield(config)
        shield(frame, torch.zeros(1, 3), torch.full((1,), REST))
        points, valid = shield._points[0, 0], shield._valid[0, 0]
        columns = 160 // shield.config.column_stride
        near, far = points[columns // 2 - 1], points[columns // 2]
        extra = points[columns:][valid[columns:]]
        eye = torch.tensor([CameraConfig().mount_forward, 0.0])
        towards_far = torch.allclose(_cross(extra - near, far - near), torch.zeros(len(extra)), atol=1e-5)
        on_ray = torch.allclose(_cross(extra - near, near - eye), torch.zeros(len(extra)), atol=1e-5)
        ahead = torch.linalg.vector_norm(extra - near, dim=1)
        if want == (0, 0):
            assert len(extra) == 0
        elif want[0]:  # all on the segment towards the far point, 5 cm apart
            assert len(extra) == want[0] and towards_far
            assert torch.allclose(ahead, torch.arange(1, want[0] + 1) * EXTEND_SPACING, atol=1e-5)
        else:  # all behind the near point along its ray, 5 cm apart
            assert len(extra) == want[1] and on_ray
            assert torch.allclose(ahead, torch.arange(1, want[1] + 1) * EXTEND_SPACING, atol=1e-5)
            assert bool((torch.linalg.vector_norm(extra - eye, dim=1) > torch.linalg.vector_norm(near - eye)).all())


def _column_frame(depth: torch.Tensor) -> torch.Tensor:
    """A frame (1, H, W) whose every column reads ``depth`` (W,), metres (inf: nothing)."""
    from torchrl_explore.sim.config import CameraConfig

    camera = CameraConfig()
    column = torch.where(torch.isfinite(depth), depth, torch.tensor(math.nan))
    return column[None, None, :].expand(1, camera.height, camera.width).clone()


def _edge_wall() -> tuple[torch.Tensor, torch.Tensor]:
    """The point 1 m along the view's right edge ray (camera frame) and the normal of a wall
    through it 40 degrees off that ray."""
    from torchrl_explore.batched.render import column_lateral
    from torchrl_explore.sim.config import CameraConfig

    bearing = math.atan(float(column_lateral(CameraConfig())[-1]))
    centre = torch.tensor([math.cos(bearing), math.sin(bearing)])
    return centre, torch.tensor([math.cos(bearing + math.radians(50)), math.sin(bearing + math.radians(50))])


def _wall_frame(normal: torch.Tensor, offset: float, pose: torch.Tensor) -> torch.Tensor:
    """The frame of a robot at ``pose`` (x, y, yaw: in the first frame's base frame) before the
    wall ``normal . (p - eye) = offset`` (p in that base frame, ``eye`` the camera there)."""
    from torchrl_explore.batched.render import column_lateral
    from torchrl_explore.sim.config import CameraConfig

    camera = CameraConfig()
    eye = torch.tensor([camera.mount_forward, 0.0])
    cos, sin = math.cos(float(pose[2])), math.sin(float(pose[2]))
    turn = torch.tensor([[cos, -sin], [sin, cos]])
    rays = torch.stack([torch.ones(camera.width), column_lateral(camera)], -1) @ turn.T
    here = pose[:2] + turn @ eye - eye
    depth = (offset - normal @ here) / (rays @ normal)
    return _column_frame(torch.where(depth > 0, depth, torch.full_like(depth, math.inf)))


@pytest.mark.parametrize("surface, extended", [("wall", True), ("cylinder", False)])
def test_a_surface_at_the_view_s_edge_is_followed_on_only_where_it_is_straight(surface, extended):
    """The view's right edge cuts, 1 m off, a flat wall at a slant or a 0.2 m cylinder through its
    middle (every column reads the same depth down the frame). The wall is followed 0.5 m past
    the edge (``extend``), on its own line; the cylinder's edge turns away (by 11 degrees over
    the columns the shield follows it through), and its tangent, which would wall off the floor
    beside it, is not laid."""
    from torchrl_explore.batched.render import column_lateral
    from torchrl_explore.sim.config import CameraConfig

    camera = CameraConfig()
    lateral = column_lateral(camera)  # metres to the left per metre of depth, per column
    centre, normal = _edge_wall()
    if surface == "wall":
        frame = _wall_frame(normal, float(normal @ centre), torch.zeros(3))
    else:  # the nearer of a ray's two crossings of the circle
        rays = torch.stack([torch.ones_like(lateral), lateral], -1)  # a column's point per metre of depth
        a, b, c = (rays * rays).sum(-1), -2 * rays @ centre, float(centre @ centre) - 0.2 ** 2
        disc = b * b - 4 * a * c
        frame = _column_frame(torch.where(disc > 0, (-b - disc.clamp(min=0).sqrt()) / (2 * a), torch.full_like(a, math.inf)))
    shield = DepthShield(ShieldConfig())
    shield(frame, torch.zeros(1, 3), torch.full((1,), REST))
    kept, reach = len(range(0, camera.width, shield.config.column_stride)), len(shield._edge_reach)
    right = slice(kept + reach, kept + 2 * reach)  # the right edge's points, after the left's
    points, valid = shield._points[0, 0, right], shield._valid[0, 0, right]
    assert int(valid.sum()) == (reach if extended else 0)
    if extended:  # on the wall's line, beyond the edge column's point
        eye = torch.tensor([camera.mount_forward, 0.0])
        assert torch.allclose((points - eye) @ normal, (normal @ centre).expand(reach), atol=1e-4)


@pytest.mark.parametrize("wall_there", [False, True])
def test_a_guess_a_later_frame_sees_through_is_dropped(wall_there):
    """The wall of the test above, followed past the view's right edge (seen in the right quarter of
    the view: the edge of what is seen casts a shadow); then the robot turns right twice, bringing
    those points into view. Where the later frames read nothing there (a box's
    face followed on past its corner, into the gap beside it), the guess is dropped (``carve``),
    and kept without it; where they read the wall, it stays. What the frames read, and the
    shadow, are never dropped."""
    from torchrl_explore.batched.motion import COMMAND_RESPONSE, step_poses
    from torchrl_explore.sim.config import CameraConfig

    camera = CameraConfig()
    centre, normal = _edge_wall()
    offset = float(normal @ centre)
    response = torch.tensor(COMMAND_RESPONSE)
    for carve in (True, False):
        shield = DepthShield(ShieldConfig(carve=carve))
        kept, reach = len(range(0, camera.width, shield.config.column_stride)), len(shield._edge_reach)
        right = slice(kept + reach, kept + 2 * reach)
        pose, previous = torch.zeros(1, 3), torch.full((1,), REST)
        frame = _wall_frame(normal, offset, pose[0])
        frame[..., :3 * camera.width // 4] = math.nan
        shield(frame, torch.zeros(1, 3), previous)
        edges = torch.zeros_like(shield._valid[0, 0])
        edges[kept:kept + 2 * reach] = True
        first = shield._valid[0, 0].clone()
        assert int(first[right].sum()) == reach and int(first[kept + 2 * reach:].sum()) > 0  # the shadow's points
        seen = first[~edges]
        for _ in range(2):
            action = torch.full((1,), RIGHT)
            pose, previous = step_poses(pose, previous, action, response), action
            frame = _wall_frame(normal, offset, pose[0]) if wall_there else _column_frame(torch.full((camera.width,), math.inf))
            shield(frame, torch.zeros(1, 3), action)
        guessed = shield._valid[0, 2, right]  # the first frame's guess, two frames on
        assert int(guessed.sum()) == (reach if wall_there or not carve else 0)
        assert torch.equal(shield._valid[0, 2][~edges], seen)


#: Seed 2's commands in the cross on pybullet (episode 3, steps 410-430) from the pose at step 410:
#: up the east arm, left into the top leg, then towards the corner where the north arm opens.
CROSS_POSE, CROSS_COMMANDS = (6.54, 2.852, 1.164), (1, 1, 0, 0, 2, 0, 1, 0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 0, 2, 0, 2)


def test_the_wall_behind_a_corner_s_end_is_taken_to_be_there():
    """Those commands bring the robot (batched backend) beside the corner it saw end, the wall
    round it never in view; a right turn there meets that wall within 0.6 m, forward does not.
    Without ``shadow`` the shield lets a right-first network turn; with it, it goes forward."""
    from tensordict import TensorDict

    chosen = {}
    for shadow in (0.0, 0.3):
        env = BatchedCorridorEnv("data/worlds/cross_ring.json", num_envs=2, seed=0, max_episode_steps=100)
        td = env.reset(TensorDict({"start_pose": torch.tensor([CROSS_POSE] * 2)}, batch_size=[2]))
        shield, last = DepthShield(ShieldConfig(shadow=shadow)), torch.full((2,), REST)
        for command in CROSS_COMMANDS:
            shield(td["depth"], torch.zeros(2, 3), last)
            td["action"] = last = torch.full((2,), command)
            td = env.step(td)["next"]
            assert not td["done"].any()
        chosen[shadow] = int(shield(td["depth"], torch.tensor([[0.0, 0.5, 1.0]] * 2), last)[0])
        td["action"] = torch.tensor([RIGHT, FORWARD])
        assert env.step(td)["next", "done"][:, 0].tolist() == [True, False]
    assert chosen == {0.0: RIGHT, 0.3: FORWARD}


def test_a_wall_ahead_is_not_driven_into_and_a_reset_robot_forgets_it():
    """A wall 0.7 m ahead across the whole view: forward would be inside 0.6 m next step, so a
    network that says forward is turned; a robot reset after seeing it, shown an empty view,
    goes forward again, while the other robot, which still remembers, does not."""
    from torchrl_explore.batched.render import row_background
    from torchrl_explore.sim.config import CameraConfig

    wall = torch.full((2, 120, 160), 0.7)
    shield = DepthShield()
    q = torch.tensor([FORWARD_FIRST, FORWARD_FIRST])
    assert (shield(wall, q, torch.full((2,), REST)) != FORWARD).all()
    shield.reset(torch.tensor([True, False]))
    empty = row_background(CameraConfig())[None, :, None].expand(2, -1, 160).clone()
    chosen = shield(empty, q, torch.full((2,), REST))
    assert int(chosen[0]) == FORWARD and int(chosen[1]) != FORWARD


def test_the_shield_reads_pybullet_frames_and_motion_too():
    """The pybullet robot (its own physics, not the batched motion table) with the forward-first
    network, shielded, in the circular corridor: it lasts 60 steps where the bare one crashes
    within 25, through GreedyPolicy's single-frame path (NaN-free frames, REST at the start)."""
    from torchrl_explore.envs import CorridorEnv

    env = CorridorEnv("circular_corridor", start="jitter", max_episode_steps=60)
    try:
        lasted = {}
        for name, shield in (("bare", None), ("shielded", DepthShield())):
            obs, _ = env.reset(seed=3)
            last, steps = REST, 0
            for steps in range(1, 61):
                q = torch.tensor([FORWARD_FIRST])
                action = int(shield(torch.as_tensor(obs["depth"])[None], q, torch.tensor([last]))[0]) \
                    if shield is not None else FORWARD
                obs, _, terminated, truncated, _ = env.step(action)
                last = action
                if terminated or truncated:
                    break
            lasted[name] = steps
    finally:
        env.close()
    assert lasted["bare"] <= 25
    assert lasted["shielded"] == 60


@pytest.mark.parametrize("bad", [{"memory": True}, {"memory": 0}, {"horizon": 6}, {"margin": -0.1},
                                 {"extend": 3.0}, {"column_stride": 1.5}, {"horizn": 3}, {"onward": 1},
                                 {"fill": "yes"}, {"shadow": 1.5}, {"shadow": -0.1}, [3]])
def test_a_bad_shield_config_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="shield|Shield"):
        ShieldConfig.from_dict(bad)


def test_frames_of_another_size_are_refused():
    with pytest.raises(ValueError, match="120x160"):
        DepthShield()(torch.ones(1, 60, 80), torch.zeros(1, 3), torch.full((1,), REST))


@pytest.fixture(scope="module")
def shielded(tmp_path_factory):
    """The shipped explorer exported with a shield of horizon 2."""
    from torchrl_explore.control.run_folder import export_policy

    path = tmp_path_factory.mktemp("shield") / "explorer-shielded.pt"
    return export_policy("explorer", path, shield=ShieldConfig(horizon=2))


def test_a_policy_file_carries_its_shield_to_evaluate_and_drive(shielded, tmp_path):
    """``export-policy --shield``: the file's shield is what ``evaluate`` (both backends) and
    ``drive`` use (the shipped explorer carries the default one), ``shield=False`` drives the
    network alone (the results table tells the two apart), and a malformed shield in a file is one
    error naming it."""
    from torchrl_explore.batched.evaluation import run_batched_episodes
    from torchrl_explore.control.evaluation import evaluate_policy
    from torchrl_explore.control.results import summarise
    from torchrl_explore.control.run_folder import RunFolderError, load_policy
    from torchrl_explore.deploy import DepthPolicy

    assert load_policy(shielded)[2]["shield"] == ShieldConfig(horizon=2)
    for name in ("explorer", "explorer-s1", "explorer-s2"):  # the shipped explorer's three files
        assert load_policy(__import__("torchrl_explore").control.shipped.policy_path(name))[2]["shield"] == ShieldConfig()
    for run_episodes in (None, run_batched_episodes):
        report = evaluate_policy(shielded, "circular_corridor", episodes=1, max_steps=20, progress=False,
                                 run_episodes=run_episodes)
        assert report["shield"] == ShieldConfig(horizon=2).to_dict()
        assert report["episodes"][0]["overridden"] >= 0
        bare = evaluate_policy(shielded, "circular_corridor", episodes=1, max_steps=20, progress=False,
                               run_episodes=run_episodes, shield=False)
        assert bare["shield"] is None and bare["episodes"][0]["overridden"] == 0
        for r in (report, bare):
            r["group"] = "explorer-shielded"
        assert [row["group"] for row in summarise([report, bare])] == ["explorer-shielded + shield", "explorer-shielded"]
    assert DepthPolicy(shielded)._greedy.shield_config == ShieldConfig(horizon=2)

    payload = torch.load(shielded, weights_only=True)
    payload["shield"] = {"horizon": "three"}
    broken = tmp_path / "broken.pt"
    torch.save(payload, broken)
    with pytest.raises(RunFolderError, match="shield"):
        load_policy(broken)


def test_evaluate_counts_the_commands_the_shield_changed(shielded):
    """In complex_world on the batched backend, the shield changes a few of the explorer's
    commands (it would not be there otherwise) and far from most; ``overridden`` counts them
    (its sum equals the trace's commands that are not the Q-values' argmax)."""
    from torchrl_explore.batched.evaluation import run_batched_episodes
    from torchrl_explore.control.evaluation import evaluate_policy

    report = evaluate_policy(shielded, "complex_world", episodes=4, max_steps=150, progress=False,
                             run_episodes=run_batched_episodes, trace=True)
    changed = sum(e["overridden"] for e in report["episodes"])
    steps = sum(e["steps"] for e in report["episodes"])
    rows = [row for trace in report["traces"] for row in trace]
    assert changed == sum(int(row[5] != int(np.argmax(row[6:9]))) for row in rows)
    assert 0 < changed < 0.2 * steps
    assert not math.isnan(report["mean_steps"])


def test_the_command_line_exports_evaluates_and_refuses_shields(tmp_path, capsys):
    """``export-policy --shield JSON`` writes a file whose ``evaluate`` report names its shield,
    ``evaluate --no-shield`` drives without it, and a shield option that is not JSON or not known
    is one line of error (exit status 2) that writes nothing."""
    import json

    from torchrl_explore.cli import main

    out = tmp_path / "shielded.pt"
    assert main(["export-policy", "explorer", str(out), "--shield", '{"horizon": 2}']) == 0
    for flags, shield in (([], {"horizon": 2}), (["--no-shield"], None), (["--shield", "{}"], {})):
        report = tmp_path / "report.json"
        assert main(["evaluate", "--policy", str(out), "--world", "straight_corridor", "--episodes", "1",
                     "--max-steps", "5", "--backend", "batched", "--json", str(report), *flags]) == 0
        got = json.loads(report.read_text())["shield"]
        assert got == (None if shield is None else ShieldConfig(**shield).to_dict())
    for bad in ("{horizon: 2}", '{"horizn": 2}'):
        capsys.readouterr()
        assert main(["export-policy", "explorer", str(tmp_path / "bad.pt"), "--shield", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "shield" in err[0]
        assert not (tmp_path / "bad.pt").exists()


def test_bench_shield_smoke():
    """bench_shield.py runs and reports the shield's and the policy's time a step (tiny sizes)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_shield.py"
    done = subprocess.run([sys.executable, str(bench), "--robots", "1", "2", "--steps", "3"], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout)
    assert [r["robots"] for r in report["results"]] == [1, 2] and report["config"] == ShieldConfig().to_dict()
    assert all(r["shield_ms"]["median"] > 0 and r["policy_ms"]["median"] > 0 for r in report["results"])


def test_frames_faster_than_the_simulator_s_steps_move_the_memory_by_the_time_between_them():
    """A robot's camera gives frames faster than the 0.5 s steps: two frames a quarter second
    apart, driving forward, move what the shield remembers as far as one frame half a second on."""
    wall = torch.full((1, 120, 160), 2.0)
    halves, whole = DepthShield(), DepthShield()
    forward = torch.full((1,), FORWARD)
    for shield in (halves, whole):
        shield(wall, torch.zeros(1, 3), torch.full((1,), REST))
        shield(wall, torch.zeros(1, 3), forward)  # one step of forward: primes the previous command
    halves(wall, torch.zeros(1, 3), forward, elapsed=0.25)
    halves(wall, torch.zeros(1, 3), forward, elapsed=0.25)
    whole(wall, torch.zeros(1, 3), forward)
    # the oldest frame: seen two frames ago by `whole`, three by `halves`, the same wall points
    assert torch.allclose(halves._points[0, 3], whole._points[0, 2], atol=1e-5)
    assert not torch.allclose(halves._points[0, 2], whole._points[0, 2], atol=1e-3)


def test_a_shielded_policy_driven_at_other_speeds_is_refused_and_export_can_drop_the_shield(shielded, tmp_path):
    from torchrl_explore.control.run_folder import export_policy, load_policy
    from torchrl_explore.deploy import DeployError, DepthPolicy, DriveConfig

    with pytest.raises(DeployError, match="shield"):
        DepthPolicy(shielded, DriveConfig(linear_speed=0.4))
    bare = export_policy(shielded, tmp_path / "bare.pt", shield=False)
    assert load_policy(bare)[2]["shield"] is None
    DepthPolicy(bare, DriveConfig(linear_speed=0.4))  # no shield, any speed
    assert load_policy(export_policy(shielded, tmp_path / "kept.pt"))[2]["shield"] == ShieldConfig(horizon=2)


@pytest.mark.parametrize("horizon, hold", [(3, 5), (2, 0), (1, 4)])
def test_the_look_ahead_s_poses_are_each_sequence_driven_step_by_step(horizon, hold):
    """The look-ahead reads every sequence's poses from one table per command before it: each
    sequence's steps there are its own commands (``horizon`` branching, the last held ``hold``
    steps) driven one by one through the motion model from the robot's pose."""
    from torchrl_explore.batched.motion import COMMAND_RESPONSE, step_poses
    from torchrl_explore.control.shield import _plans

    response = torch.tensor(COMMAND_RESPONSE)
    plans, steps_of = _plans(horizon, hold, response)
    assert steps_of.shape == (3 ** horizon, horizon + hold)
    for before in range(4):
        for sequence in range(3 ** horizon):
            commands = [sequence // 3 ** (horizon - 1 - j) % 3 for j in range(horizon)]
            commands += commands[-1:] * hold
            pose, previous = torch.zeros(1, 3), torch.tensor([before])
            for step, command in enumerate(commands):
                pose = step_poses(pose, previous, torch.tensor([command]), response)
                previous = torch.tensor([command])
                assert torch.allclose(plans[before, steps_of[sequence, step]], pose[0], atol=1e-6)
