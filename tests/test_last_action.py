"""The last command as a second input of the control network (``DQNConfig.last_action``): the
network, the training env's transform, the policy file, and every place a policy drives (test
episodes on both backends, deploy)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_explore.commands import REST
from torchrl_explore.control import run_folder
from torchrl_explore.control.config import preset
from torchrl_explore.control.evaluation import GreedyPolicy, mean_q, run_episode
from torchrl_explore.control.network import FEATURE_SHAPE, LAST_ACTION, ControlNet, make_actor
from torchrl_explore.control.train_env import TrainEnv
from torchrl_explore.envs import CorridorEnv

from conftest import assert_batched_episodes_drive_as_one_robot_each, last_action_policy


def test_the_network_reads_the_last_command_one_hot_beside_its_first_hidden_layer():
    plain, reading = ControlNet((8, 8, 8)), ControlNet((8, 8, 8), last_action=True)
    # The plain network's layout is the one every earlier policy file was written with.
    assert plain.mlp[0].weight.shape == reading.mlp[0].weight.shape == (8, int(np.prod(FEATURE_SHAPE)))
    assert plain.mlp[2].weight.shape == (8, 8) and reading.mlp[2].weight.shape == (8, 12)
    features = torch.rand(1, *FEATURE_SHAPE).expand(4, *FEATURE_SHAPE)  # one frame, four times
    q = reading(features, torch.tensor([0, 1, 2, REST]))
    assert q.shape == (4, 3) and len({tuple(row) for row in q.tolist()}) == 4  # each command its own Q
    assert torch.allclose(reading(features[:1], torch.tensor([2])), q[2:3])


@pytest.mark.parametrize("backend", ["pybullet", "batched"])
def test_the_training_env_hands_out_the_command_taken_and_rest_after_each_reset(backend):
    envs = 4 if backend == "batched" else 1
    env = TrainEnv("circular_corridor", None, preset("tuned").env, backend=backend, envs=envs, last_action=True)()
    env.set_seed(3)
    td = env.reset()
    assert (td[LAST_ACTION] == REST).all()
    shape = td.batch_size
    generator, resets = torch.Generator().manual_seed(0), 0
    for _ in range(60):
        td["action"] = torch.randint(0, 3, shape, generator=generator)
        taken = td["action"].clone()
        out, td = env.step_and_maybe_reset(td)
        done = out["next", "done"].reshape(shape)
        assert torch.equal(out["next", LAST_ACTION], taken)  # what the transition stores
        assert torch.equal(td[LAST_ACTION], torch.where(done, REST, taken))  # what the policy acts on next
        resets += int(done.sum())
    assert resets > 0  # random commands crash: the reset path ran (partial resets on the batched backend)


def test_a_policy_file_keeps_the_input_and_the_greedy_policy_feeds_its_own_commands_back(tmp_path):
    path = last_action_policy(tmp_path)
    perception, actor, meta = run_folder.load_policy(path)
    assert actor.in_keys == ["features", LAST_ACTION] and meta["dqn"]["last_action"]
    policy = GreedyPolicy(perception, actor)
    env = CorridorEnv("circular_corridor")
    frames = [env.reset(seed=s)[0]["depth"] for s in range(8)]
    env.close()
    last, expected = REST, []
    for frame in frames:  # by hand: each frame with the command chosen on the one before
        q = actor.module[0].module(policy.features(frame), torch.tensor(last))
        last = int(q.argmax())
        expected.append(last)
    assert [policy(f) for f in frames] == expected == [0, 1, 2, 0, 1, 2, 0, 1]
    assert policy.last_action == expected[-1]
    policy.rest()
    assert policy(frames[0]) == expected[0]
    at_rest_only = [int(actor.module[0].module(policy.features(f), torch.tensor(REST)).argmax()) for f in frames]
    assert at_rest_only != expected  # the policy above does depend on it: this test would see it ignored
    q_rest = torch.stack([actor.module[0].module(policy.features(f), torch.tensor(REST)) for f in frames])
    # float32: one batch against eight single frames differ in the last bits (1e-10 on a Q-value of 3e-4)
    assert mean_q(actor, torch.stack([policy.features(f) for f in frames])) == pytest.approx(q_rest.mean(0).tolist(), abs=1e-6)


def test_a_policy_file_without_the_key_loads_as_a_network_without_the_input(tmp_path):
    path = run_folder.save_policy(tmp_path, make_actor((8, 8, 8)), preset("tuned"), None, "circular_corridor")
    payload = torch.load(path, weights_only=True)
    del payload["last_action"]  # as written before the input existed
    torch.save(payload, path)
    _, actor, _ = run_folder.load_policy(path)
    assert actor.in_keys == ["features"]


def test_episodes_start_at_rest_and_both_backends_feed_the_last_command(tmp_path):
    perception, actor, _ = run_folder.load_policy(last_action_policy(tmp_path))
    policy = GreedyPolicy(perception, actor)
    env = CorridorEnv("circular_corridor")
    first = run_episode(env, policy, 40, seed=1)
    policy.last_action = 1  # left over from another episode (next: right, not left): the next one starts at rest all the same
    assert run_episode(env, policy, 40, seed=1).trajectory == first.trajectory
    env.close()
    assert_batched_episodes_drive_as_one_robot_each(perception, actor, max_steps=40)
