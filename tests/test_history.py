"""Earlier frames as an input of the control network (``DQNConfig.history``): the pooling, the
training env's transform, the network, the policy file, and every place a policy drives (test
episodes on both backends, deploy through :class:`GreedyPolicy`)."""

from __future__ import annotations

import pytest
import torch

from torchrl_explore.commands import MIRRORED, REST
from torchrl_explore.control import run_folder
from torchrl_explore.control.config import DQNConfig, preset
from torchrl_explore.control.evaluation import GreedyPolicy, mean_q, run_episode
from torchrl_explore.control.memory import FeatureHistory
from torchrl_explore.control.network import FEATURE_SHAPE, HISTORY, ControlNet, control_net, make_actor
from torchrl_explore.control.run_folder import RunFolderError
from torchrl_explore.control.train_env import TrainEnv
from torchrl_explore.envs import CorridorEnv
from torchrl_explore.transforms import make_history_transform, pool_features

from conftest import assert_batched_episodes_drive_as_one_robot_each

STEPS = (1, 3)


def _expected(episode: list[torch.Tensor], steps=STEPS) -> torch.Tensor:
    """The history by hand: the pooled frame ``s`` steps back, or the episode's first frame."""
    return torch.stack([episode[max(len(episode) - 1 - s, 0)] for s in steps])


def test_pooling_averages_5x5_cells_and_commutes_with_the_mirror():
    x = torch.rand(2, *FEATURE_SHAPE)
    pooled = pool_features(x)
    assert pooled.shape == (2, 64, 3, 4)
    assert torch.allclose(pooled[1, 3, 2, 1], x[1, 3, 10:15, 5:10].mean())
    assert torch.allclose(pool_features(x.flip(-1)), pooled.flip(-1))  # what the symmetric network relies on
    with pytest.raises(ValueError, match="14 x 20 maps do not split into 5 x 5 cells"):
        pool_features(torch.rand(64, 14, 20))


@pytest.mark.parametrize("backend", ["pybullet", "batched"])
def test_the_training_env_hands_out_the_frames_steps_back_and_starts_each_episode_from_its_first(backend):
    envs = 4 if backend == "batched" else 1
    env = TrainEnv("circular_corridor", None, preset("tuned").env, backend=backend, envs=envs, history=STEPS)()
    assert env.observation_spec[HISTORY].shape[-4:] == (2, 64, 3, 4)
    env.set_seed(3)
    td = env.reset()
    flat = lambda t: t.reshape(envs, *t.shape[len(td.batch_size):])  # noqa: E731  (one robot: no batch dim)
    episodes = [[p] for p in pool_features(flat(td["features"]))]
    for i in range(envs):
        assert torch.equal(flat(td[HISTORY])[i], _expected(episodes[i]))
    generator, resets = torch.Generator().manual_seed(0), 0
    for _ in range(40):
        td["action"] = torch.randint(0, 3, td.batch_size, generator=generator)
        out, td = env.step_and_maybe_reset(td)
        done = flat(out["next", "done"]).reshape(envs)
        for i, p in enumerate(pool_features(flat(out["next", "features"]))):
            episodes[i].append(p)
            assert torch.allclose(flat(out["next", HISTORY])[i], _expected(episodes[i]))  # what the transition stores
            if done[i]:  # what the policy acts on next: the new episode's first frame only
                episodes[i] = [pool_features(flat(td["features"])[i])]
                resets += 1
            assert torch.allclose(flat(td[HISTORY])[i], _expected(episodes[i]))
    assert resets > 0  # random commands crash: the reset path ran (partial resets on the batched backend)


def test_the_policy_side_memory_keeps_what_the_env_transform_keeps():
    torch.manual_seed(0)
    frames = torch.rand(7, 2, *FEATURE_SHAPE)
    memory = FeatureHistory((2, 4))
    episode = []
    for t, x in enumerate(frames):
        if t == 5:
            memory.reset()
            episode = []
        episode.append(pool_features(x))
        assert torch.equal(memory(x), torch.stack([_expected([e[i] for e in episode], (2, 4)) for i in range(2)]))
    with pytest.raises(ValueError, match="at least one step back"):
        make_history_transform(())


@pytest.mark.parametrize("last_action", [False, True])
def test_the_network_reads_the_history_and_stays_mirror_symmetric(last_action):
    torch.manual_seed(0)
    features, history = torch.rand(5, *FEATURE_SHAPE), torch.rand(5, 2, 64, 3, 4)
    last = [torch.tensor([0, 1, 2, 3, 0])] if last_action else []
    mirrored_last = [torch.tensor(MIRRORED)[last[0]]] if last_action else []
    for symmetric in (True, False):
        net = ControlNet((32, 16, 8), last_action=last_action, mirror_symmetric=symmetric, history=STEPS)
        assert net.mlp[0].weight.shape == (32, 64 * 15 * 20 + 2 * 64 * 3 * 4)
        q = net(features, *last, history)
        assert not torch.allclose(q, net(features, *last, torch.rand(5, 2, 64, 3, 4)))  # it reads the history
        q_mirror = net(features.flip(-1), *mirrored_last, history.flip(-1))
        assert torch.allclose(q, q_mirror[:, [2, 1, 0]], atol=1e-6) == symmetric  # exact for the symmetric one only


def _history_policy(folder):
    """A policy file whose network compares the frame with its history: Q(forward), Q(left) and
    Q(right) are the mean feature of the frame, of the frame 1 step back and of the frame 3 steps
    back (forward on a tie), so that a test can tell whether it was given the right history."""
    actor = make_actor((8, 8, 8), last_action=True, history=STEPS)
    mlp, frame, pooled = control_net(actor).mlp, 64 * 15 * 20, 64 * 3 * 4
    with torch.no_grad():
        for layer in (mlp[0], mlp[2], mlp[4], mlp[6]):
            layer.weight.zero_(), layer.bias.zero_()
        mlp[0].weight[0, :frame] = 1 / frame
        mlp[0].weight[1, frame:frame + pooled] = 1 / pooled
        mlp[0].weight[2, frame + pooled:] = 1 / pooled
        for unit in range(3):
            mlp[2].weight[unit, unit] = mlp[4].weight[unit, unit] = 1.0
        mlp[6].weight[1, 0] = mlp[6].weight[0, 1] = mlp[6].weight[2, 2] = 1.0
        mlp[6].bias[1] = 1e-6
    config = preset("tuned").replace(last_action=True, history=STEPS)
    return run_folder.save_policy(folder, actor, config, None, "circular_corridor", path=folder / "history.pt")


def test_a_policy_file_keeps_the_steps_and_the_greedy_policy_remembers_its_own_frames(tmp_path):
    perception, actor, meta = run_folder.load_policy(_history_policy(tmp_path))
    assert actor.in_keys == ["features", "last_action", HISTORY] and tuple(meta["dqn"]["history"]) == STEPS
    policy = GreedyPolicy(perception, actor)
    env = CorridorEnv("circular_corridor", start="route")  # frames of different places
    frames = [env.reset(seed=s)[0]["depth"] for s in range(8)]
    env.close()
    net, last, episode, expected, without = control_net(actor), torch.tensor(3), [], [], []
    for frame in frames:  # by hand: each frame with the pooled frames 1 and 3 before it
        x = policy.features(frame)
        episode.append(pool_features(x))
        last = net(x, last, _expected(episode)).argmax()
        expected.append(int(last))
        without.append(int(net(x, last, _expected([pool_features(x)])).argmax()))
    assert [policy(f) for f in frames] == expected and len(set(expected)) == 3
    assert without != expected  # the policy above does depend on its history: this test would see it ignored
    policy.rest()
    assert policy(frames[0]) == expected[0]  # after a stop the first frame is the first again
    states = torch.stack([policy.features(f) for f in frames])  # the state set of Fig. 5: each seen from rest, alone
    q = torch.stack([net(x, torch.tensor(REST), _expected([pool_features(x)])) for x in states])
    assert mean_q(actor, states) == pytest.approx(q.mean(0).tolist())


def test_a_policy_file_with_bad_steps_is_refused_with_its_name(tmp_path):
    path = _history_policy(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["history"] = [3, 1]
    torch.save(payload, path)
    with pytest.raises(RunFolderError, match=r"history\.pt: history steps must be .* increasing order, got \[3, 1\]"):
        run_folder.load_policy(path)


def test_episodes_on_both_backends_feed_the_history(tmp_path):
    perception, actor, _ = run_folder.load_policy(_history_policy(tmp_path))
    policy = GreedyPolicy(perception, actor)
    env = CorridorEnv("circular_corridor")
    first = run_episode(env, policy, 30, seed=1)
    policy(env.reset(seed=5)[0]["depth"])  # frames left over from another episode: the next one forgets them
    assert run_episode(env, policy, 30, seed=1).trajectory == first.trajectory
    env.close()
    assert_batched_episodes_drive_as_one_robot_each(perception, actor, max_steps=30)


@pytest.mark.parametrize("steps, message", [
    ([0, 8], r"whole numbers >= 1 in increasing order, got \[0, 8\]"),
    ([16, 8], r"increasing order, got \[16, 8\]"),
    ([8, 8], r"increasing order, got \[8, 8\]"),
    ("8", r"a list of steps back, e.g. \[8, 16, 24\], got '8'"),
    (8, r"a list of steps back"),
])
def test_bad_steps_are_refused_by_the_config(steps, message):
    with pytest.raises(ValueError, match=message):
        DQNConfig(history=steps)


def test_the_config_takes_a_list_and_refuses_a_trainable_cnn():
    assert DQNConfig(history=[8, 16, 24]).history == (8, 16, 24)  # as config.json gives it back
    with pytest.raises(ValueError, match="history needs frozen features"):
        DQNConfig(history=(8,), finetune_perception=True)
    with pytest.raises(ValueError, match="history needs frozen features, not a trainable perception CNN"):
        from torchrl_explore.perception.model import PerceptionNet
        make_actor((8, 8, 8), PerceptionNet(), history=(8,))
