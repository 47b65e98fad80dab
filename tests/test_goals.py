"""The goal of an episode: progress, not survival (a circling robot survives but explores nothing)."""

from __future__ import annotations

import pytest

from torchrl_explore.control.config import PRESETS
from torchrl_explore.control.evaluation import Episode, goal_met, outcome, rank_episodes, run_episode
from torchrl_explore.envs import LEFT, CorridorEnv
from torchrl_explore.teleop import Expert


def _always_left(depth):
    return LEFT


def test_outcome_needs_progress_on_loops_and_the_end_on_open_routes():
    lapped = Episode(1000, 1000, "time_limit", distance=120.0, laps=7, progress=118.0, loop=True)
    backwards = Episode(1000, 1000, "time_limit", distance=120.0, laps=0, progress=-100.0, loop=True)
    circled = Episode(1000, 1000, "time_limit", distance=120.0, laps=0, progress=59.0, loop=True)
    crashed = Episode(-20, 30, "min_depth", distance=3.6, laps=0, progress=3.5, loop=True)
    assert [outcome(e) for e in (lapped, backwards, circled, crashed)] == ["goal", "goal", "circling", "min_depth"]
    at_end = Episode(-20, 30, "min_depth", distance=3.7, laps=0, route_fraction=0.95, progress=3.6, loop=False)
    short = Episode(-30, 20, "min_depth", distance=2.5, laps=0, route_fraction=0.6, progress=2.4, loop=False)
    wandered = Episode(40, 40, "time_limit", distance=5.0, laps=0, route_fraction=0.7, progress=2.7, loop=False)
    spun = Episode(40, 40, "time_limit", distance=5.0, laps=0, route_fraction=0.1, progress=0.4, loop=False)
    assert [outcome(e) for e in (at_end, short, wandered, spun)] == ["goal", "min_depth", "time_limit", "circling"]
    assert goal_met(lapped) and not goal_met(circled)
    # Best weights: the goals first, the score second; circling earns the points but no goal.
    assert rank_episodes([circled, circled]) < rank_episodes([lapped, crashed]) < rank_episodes([lapped, lapped])
    assert Episode.from_summary(circled.summary()) == circled and circled.summary()["outcome"] == "circling"


@pytest.mark.parametrize("start", ["jitter", "route"])
def test_always_left_in_complex_world_is_never_a_goal(start):
    """A policy that only turns left survives on a 0.42 m circle in the 2.4 m obstacle world
    from some starts; it must never count as meeting the goal."""
    env = CorridorEnv("complex_world", start=start, max_episode_steps=150)
    episodes = [run_episode(env, _always_left, 150, seed=seed) for seed in range(12)]
    env.close()
    assert not any(goal_met(e) for e in episodes), episodes
    if start == "route":  # seeds 1, 5 and 8 circle to the time limit: the goal rule, not a crash, refuses them
        assert sum(outcome(e) == "circling" for e in episodes) >= 2, episodes


def test_no_progress_rule_ends_circling_but_never_the_expert():
    assert PRESETS["tuned"].env["no_progress_steps"] > 0 and "no_progress_steps" not in PRESETS["paper"].env
    rule = dict(start="route", max_episode_steps=150, no_progress_steps=20)
    env = CorridorEnv("complex_world", **rule)
    ended = [run_episode(env, _always_left, 150, seed=seed) for seed in (1, 5, 8)]  # the circling starts above
    assert all(e.cause == "no_progress" and e.steps < 50 for e in ended), ended
    _, info = env.reset(seed=1)
    for _ in range(30):
        _, reward, terminated, _, info = env.step(LEFT)
        if terminated:
            break
    assert terminated and reward == -50 and info["cause"] == "no_progress"

    # Resumed mid-circle in a fresh env, the count goes on where it was: the same end step.
    env.reset(seed=5)
    for _ in range(10):
        env.step(LEFT)
    state, rest = env.get_state(), 0
    fresh = CorridorEnv("complex_world", **rule)
    fresh.restore_on_next_reset(state)
    fresh.reset()
    while not fresh.step(LEFT)[2]:
        rest += 1
    fresh.close()
    env.close()
    assert 10 + rest + 1 == ended[1].steps

    for world in ("complex_world", "circular_corridor"):  # the expert drives on: new ground every few steps
        env = CorridorEnv(world, **rule)
        _, info = env.reset(seed=0)
        expert = Expert(env.world)
        for _ in range(150):
            _, _, terminated, truncated, info = env.step(expert.act(info["pose"]))
            assert not terminated, info
        env.close()
    with pytest.raises(ValueError, match="no_progress_steps"):
        CorridorEnv("circular_corridor", no_progress_steps=-1)
