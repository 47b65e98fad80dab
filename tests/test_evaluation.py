"""The fixed evaluation states of Fig. 5: where they are taken, in which world, and that a seed repeats them."""

from __future__ import annotations

import torch

from torchrl_explore.control.evaluation import collect_eval_states
from torchrl_explore.envs import CorridorEnv
from torchrl_explore.worlds import Route


class PoseProbe:
    """Stands in for the greedy policy: its "features" of a frame are the frame's mean depth, and it notes
    the world the env rendered the frame in and the robot's pose there."""

    def __init__(self, env):
        self.env, self.seen = env, []

    def features(self, depth):
        self.seen.append((self.env.world, self.env.sim.pose()))
        return torch.tensor([float(depth.mean())])


def test_eval_states_of_several_worlds_lie_on_the_route_of_the_world_they_are_rendered_in_and_repeat():
    for worlds in (["straight_corridor", "circular_corridor", "complex_world"], "random"):
        runs = []
        for used_before in (False, True):
            env = CorridorEnv(worlds)
            try:
                if used_before:  # a test env that already ran episodes must give the same states
                    env.reset(seed=123)
                    env.step(1)
                probe = PoseProbe(env)
                states = collect_eval_states(env, probe, 12, seed=3)
            finally:
                env.close()
            for world, (x, y, _) in probe.seen:
                assert abs(Route.of(world).project((x, y)).lateral) < 0.01, (world.name, x, y)
            routes = [world.route for world, _ in probe.seen]
            assert len(set(routes)) > 1  # the set covers several worlds
            runs.append((states, routes))
        assert torch.equal(runs[0][0], runs[1][0]) and runs[0][1] == runs[1][1], worlds
