"""The onward rule: a robot driving back along its own track turns round again, once in a while,
and never at a corner; the shield carries it into every env."""

from __future__ import annotations

import json
import math

import torch

from torchrl_explore.batched.env import BatchedCorridorEnv
from torchrl_explore.batched.motion import COMMAND_RESPONSE, step_poses
from torchrl_explore.commands import FORWARD, LEFT, REST, RIGHT
from torchrl_explore.control.onward import EXIT_RELEASE, MOUTH_ALIGNED, QUIET, RELEASE, OnwardRule
from torchrl_explore.control.shield import DepthShield, ShieldConfig

EVERY = torch.ones(1, 3, dtype=torch.bool)  # the shield allows every command


def _drive(commands, allowed=EVERY, split=1):
    """The commands the rule sends out (one robot) when its network says ``commands`` and what it
    sends is what the robot drives (each step's displacement from the motion table); with
    ``split`` frames a step, each moving the robot that share of a step, the first frame's."""
    rule = OnwardRule(1, torch.device("cpu"))
    sent, previous = [], REST
    for wanted in commands:
        for frame in range(split):
            out = int(rule(torch.tensor([wanted]), allowed))
            rule.move(torch.tensor([COMMAND_RESPONSE[previous][out]]) / split)
            previous = out
            if frame == 0:
                sent.append(out)
    return sent, rule


def test_a_u_turn_is_turned_round_again_the_way_it_was_turning():
    """20 steps on, 11 turning left (a U-turn: 3.2 rad), then a network that says forward: a few
    steps back along the track the rule turns the robot left again until it faces within about
    RELEASE degrees of where it was going, and only then lets forward out. Turning right, it turns right."""
    for turn, other in ((LEFT, RIGHT), (RIGHT, LEFT)):
        wanted = [FORWARD] * 20 + [turn] * 11 + [FORWARD] * 30
        sent, rule = _drive(wanted)
        assert sent[:31] == wanted[:31]
        changed = [i for i, (a, b) in enumerate(zip(sent, wanted)) if a != b]
        assert changed and all(sent[i] == turn for i in changed)
        assert other not in sent
        heading = sum(COMMAND_RESPONSE[a][b][2] for a, b in zip([REST] + sent, sent))
        assert abs(math.remainder(heading, 2 * math.pi)) < math.radians(RELEASE + 20)
        assert 4 <= len(changed) <= 12 and rule.turns == 1


def test_corners_loops_and_straight_driving_are_left_alone():
    """A 120-degree corner either way (the sharpest the worlds have), a full loop and a slalom:
    every command goes out as the network sent it (half way round the loop the robot drives back
    along its track, and the rule's turn is the loop's own)."""
    for wanted in ([FORWARD] * 20 + [LEFT] * 7 + [FORWARD] * 40,
                   [FORWARD] * 20 + [RIGHT] * 7 + [FORWARD] * 40,
                   [FORWARD] * 20 + [LEFT] * 21 + [FORWARD] * 40,
                   ([FORWARD] * 5 + [LEFT] * 4 + [FORWARD] * 5 + [RIGHT] * 4) * 6):
        sent, rule = _drive(wanted)
        assert sent == wanted
        assert rule.turns == (1 if wanted.count(LEFT) == 21 else 0)  # in the loop: the way it went on


def test_after_a_turn_round_it_keeps_quiet_for_a_while_and_the_shield_has_the_last_word():
    """A second U-turn soon after the first (a dead end's) is driven as the network says; one
    driven after more than QUIET metres is turned round again. Where the shield does not allow
    the turn, the rule's turn does not go out."""
    u_turn = [LEFT] * 11 + [FORWARD] * 30
    sent, rule = _drive([FORWARD] * 20 + u_turn + u_turn)
    assert rule.turns == 1
    far = int(QUIET / 0.125) + 10
    sent, rule = _drive([FORWARD] * 20 + u_turn + [FORWARD] * far + u_turn)
    assert rule.turns == 2
    no_left = torch.tensor([[False, True, True]])
    wanted = [FORWARD] * 20 + u_turn
    sent, rule = _drive(wanted, allowed=no_left)
    assert rule.turns == 1 and sent == wanted  # it would turn, and may not


def _dead_end_trip(depth=3.0, free_at_mouth=False):
    """A robot (its pose from the motion table) drives 3 m east, left into a dead end ``depth`` m
    deep, round at its end and out, until the rule would turn it round; round again and in (as
    the rule would have it), round at the end and out to the mouth; then right, back west, the
    way it came. Until the rule turns round a second time its commands do not go out (the shield
    allows only the network's), so the trip is the same under any rule; from then on all do.
    With ``free_at_mouth`` the shield allows every command from the mouth on (the network still
    says right, 20 steps at most). Returns the commands the network wanted and the rule sent, the
    headings (degrees, unwrapped) after each, the step the mouth was reached at and the rule."""
    rule, response = OnwardRule(1, torch.device("cpu")), torch.tensor(COMMAND_RESPONSE)
    pose, previous, heading, log = torch.zeros(1, 3), torch.full((1,), REST), 0.0, []  # heading unwrapped

    def step(wanted, free=False):
        nonlocal pose, previous, heading
        allowed = EVERY if free else torch.nn.functional.one_hot(torch.tensor([wanted]), 3).bool()
        out = rule(torch.tensor([wanted]), allowed)
        move = response[previous, out]  # (1, 3): ahead, left, turn
        pose = step_poses(pose, previous, out, response)
        rule.move(move)
        previous, heading = out, heading + math.degrees(float(move[0, 2]))
        log.append((wanted, int(out), heading))

    while pose[0, 0] < 3.0:
        step(FORWARD)
    while heading < 90:
        step(LEFT)
    while pose[0, 1] < depth - 0.6:
        step(FORWARD)
    while heading < 270:
        step(LEFT)
    while not rule.turns:
        step(FORWARD)
    while heading < 450:
        step(LEFT)
    while pose[0, 1] < depth - 0.6:
        step(FORWARD)
    while heading < 630:
        step(LEFT)
    while pose[0, 1] > 0.3:
        step(FORWARD)
    mouth = len(log)
    while heading > 540 and rule.turns < 2 and len(log) < mouth + 20:
        step(RIGHT, free=free_at_mouth)
    while rule.turns < 2 and len(log) < mouth + 40:
        step(FORWARD)
    for _ in range(30):
        step(FORWARD, free=True)
    return log, mouth, rule


def test_a_wrong_turn_out_of_a_dead_end_is_undone():
    """In a dead end the rule turns the robot round once, and lets it out the second time (the
    same piece of track, within QUIET); at the mouth the robot turns back the way it came, and
    the rule, though quiet, turns it round again, the other way (left: undoing the right turn),
    until it faces within about EXIT_RELEASE degrees of the way it had come in on."""
    log, mouth, rule = _dead_end_trip()
    assert rule.turns == 2 and rule.exits == 1
    changed = [i for i, (wanted, sent, _) in enumerate(log) if wanted != sent]
    assert changed and changed[0] > mouth and all(log[i][1] == LEFT for i in changed)
    heading = log[-1][2]
    assert abs(math.remainder(heading, 360.0)) < EXIT_RELEASE + 20  # east again, as it came in
    assert abs(math.remainder(log[mouth][2], 360.0) + 90) < 30  # it had come out facing south


def test_at_a_dead_end_s_mouth_the_turn_back_the_way_it_came_is_not_sent():
    """The same trip, with the shield allowing every command at the mouth: the network's right
    turns (back west, where the robot came from) go out as left turns until the robot faces
    within about MOUTH_ALIGNED degrees of east, the way it had come in, and it drives on east
    without a turn round: in a corridor too narrow to turn round in, the shield would not allow
    the undoing of a wrong turn (the test above)."""
    log, mouth, rule = _dead_end_trip(free_at_mouth=True)
    assert rule.turns == 1 and rule.exits == 0 and rule.vetoes > 0
    changed = [i for i, (wanted, sent, _) in enumerate(log) if wanted != sent]
    assert changed and changed[0] >= mouth and all(log[i][1] == LEFT and log[i][0] == RIGHT for i in changed)
    assert rule.vetoes == len(changed)
    assert abs(math.remainder(log[-1][2], 360.0)) < MOUTH_ALIGNED + 20  # east, as it came in


def test_the_track_is_kept_by_distance_so_faster_frames_turn_round_the_same():
    """The same drive given as frames twice as fast (each moving the robot half a step): one turn
    round, within a step of where it began and as long."""
    wanted = [FORWARD] * 20 + [LEFT] * 11 + [FORWARD] * 30
    whole, _ = _drive(wanted)
    halves, rule = _drive(wanted, split=2)
    assert rule.turns == 1
    changed = [[i for i, (a, b) in enumerate(zip(sent, wanted)) if a != b] for sent in (whole, halves)]
    assert abs(len(changed[0]) - len(changed[1])) <= 1 and abs(changed[0][0] - changed[1][0]) <= 1


def test_a_reset_robot_forgets_its_track():
    """Two robots drive to the point of a U-turn; the one reset then drives back unturned."""
    rule = OnwardRule(2, torch.device("cpu"))
    previous = [REST, REST]
    for i, wanted in enumerate([FORWARD] * 20 + [LEFT] * 11 + [FORWARD] * 30):
        if i == 31:
            rule.reset(torch.tensor([True, False]))
        out = [int(o) for o in rule(torch.tensor([wanted, wanted]), EVERY.expand(2, 3))]
        rule.move(torch.tensor([COMMAND_RESPONSE[p][o] for p, o in zip(previous, out)]))
        previous = out
    assert rule.turns == 1


def _wide_corridor(path):
    """A straight corridor 4 m wide and 16 m long, driven from x = 0 towards +x, on its right."""
    walls = [{"from": [-2.0, y], "to": [14.0, y]} for y in (-2.0, 2.0)]
    walls += [{"from": [x, -2.0], "to": [x, 2.0]} for x in (-2.0, 14.0)]
    world = {"name": "wide", "walls": walls, "start_poses": [[0.0, -1.0, 0.0]], "route": [[0, -1], [13, -1]],
             "loop": False}
    path.write_text(json.dumps(world))
    return path


def test_through_the_shield_a_network_that_turns_round_goes_on(tmp_path):
    """The batched simulator, a 4 m wide corridor, a network that drives 20 steps, makes a U-turn
    and then says forward: through the default shield the robot goes on along the route (route
    past where it turned), through the shield without the rule it drives back."""
    world = _wide_corridor(tmp_path / "wide.json")
    reached = {}
    for onward in (True, False):
        env = BatchedCorridorEnv(world, num_envs=1, start="fixed", max_episode_steps=200)
        shield = DepthShield(ShieldConfig(onward=onward))
        td, last = env.reset(), torch.full((1,), REST)
        for k in range(70):
            wanted = LEFT if 20 <= k < 31 else FORWARD
            q = torch.zeros(1, 3)
            q[0, wanted] = 1.0
            td["action"] = last = shield(td["depth"], q, last)
            td = env.step(td)["next"]
            assert not td["done"].any()
        reached[onward] = float(td["info", "pose"][0, 0])
    assert reached[True] > 4.0  # it turned round 2.9 m on
    assert reached[False] < 1.0
