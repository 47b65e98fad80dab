"""The exploration policy: epsilon-greedy that skips the actor for all-random batches and still
picks the actions (and draws the random numbers) of TorchRL's plain actor -> EGreedyModule."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_explore.control.config import preset
from torchrl_explore.control.network import FEATURE_SHAPE, make_actor, make_exploration_policy


def _frames(batch: int) -> TensorDict:
    return TensorDict({"features": torch.rand(batch, *FEATURE_SHAPE)}, [batch])


@pytest.mark.parametrize("eps", [1.0, 0.9, 0.3, 0.0])
@pytest.mark.parametrize("batch", [1, 5])
def test_same_actions_and_random_stream_as_the_plain_sequence(eps, batch):
    config = preset("paper", hidden=(16, 16, 8), eps_init=eps, eps_end=eps)
    torch.manual_seed(0)
    actor = make_actor(config.hidden)
    policy, greedy = make_exploration_policy(actor, config)
    plain = TensorDictSequential(actor, greedy)
    frames = [_frames(batch) for _ in range(40)]
    actions = {}
    for name, module in (("lazy", policy), ("plain", plain)):
        torch.manual_seed(1)
        with set_exploration_type(ExplorationType.RANDOM):
            actions[name] = torch.stack([module(td.clone())["action"] for td in frames])
        actions[name + " next draw"] = torch.rand(3)
    assert torch.equal(actions["lazy"], actions["plain"])
    assert torch.equal(actions["lazy next draw"], actions["plain next draw"])


def test_the_actor_runs_only_when_a_frame_acts_greedily():
    config = preset("paper", hidden=(16, 16, 8), eps_init=1.0, eps_end=0.0, eps_steps=1)
    actor = make_actor(config.hidden)
    policy, greedy = make_exploration_policy(actor, config)
    calls = []
    actor.register_forward_hook(lambda *args: calls.append(1))
    with set_exploration_type(ExplorationType.RANDOM):
        td = policy(_frames(4))
        assert not calls and td["action_value"].isnan().all() and td["action"].shape == (4,)
        greedy.step()  # eps 0: every frame greedy
        td = policy(_frames(4))
    assert calls and torch.equal(td["action"], td["action_value"].argmax(-1))
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # evaluation: the greedy actor
        policy(_frames(1))
    assert len(calls) == 2
