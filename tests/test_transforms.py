"""DepthPreprocess and PerceptionTransform on our env, on a foreign TorchRL env and batched."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_explore.perception import PerceptionNet, preprocess_depth, save_checkpoint
from torchrl_explore.perception import checkpoint as ckpt
from torchrl_explore.transforms import DepthPreprocess, PerceptionTransform, make_perception_transform


class WallApproachEnv(EnvBase):
    """Not ours: a minimal TorchRL env whose observation is a ``depth_image`` of a wall that comes
    nearer each step, with a share of NaN pixels as a real sensor's holes."""

    def __init__(self, shape=(120, 160), nan_fraction=0.0, max_steps=20):
        super().__init__(batch_size=())
        self.frame_shape, self.nan_fraction, self.max_steps = tuple(shape), nan_fraction, max_steps
        self.observation_spec = Composite(depth_image=Bounded(0.0, 4.5, self.frame_shape, dtype=torch.float32))
        self.action_spec = Categorical(3)
        self.reward_spec = Unbounded((1,))
        self._set_seed(0)

    def _frame(self):
        frame = torch.full(self.frame_shape, 4.0 - 0.15 * self.t)
        frame[:, : self.frame_shape[1] // 2] -= 1.0  # nearer on the left
        holes = torch.rand(self.frame_shape, generator=self.rng) < self.nan_fraction
        return frame.masked_fill(holes, float("nan"))

    def _reset(self, tensordict=None):
        self.t = 0
        return TensorDict(depth_image=self._frame(), done=torch.zeros(1, dtype=torch.bool),
                          terminated=torch.zeros(1, dtype=torch.bool))

    def _step(self, tensordict):
        self.t += 1
        done = torch.tensor([self.t >= self.max_steps])
        return TensorDict(depth_image=self._frame(), reward=torch.ones(1), done=done, terminated=done)

    def _set_seed(self, seed):
        self.rng = torch.Generator().manual_seed(seed or 0)


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return PerceptionNet()


def perceiving(env, net, **kwargs):
    return TransformedEnv(env, make_perception_transform(net, in_key="depth_image", **kwargs))


def test_foreign_env_specs_reset_and_step(net):
    env = perceiving(WallApproachEnv(), net)
    check_env_specs(env)
    spec = env.observation_spec["features"]
    assert spec.shape == (64, 15, 20) and spec.dtype == torch.float32
    assert env.observation_spec["depth_image"].shape == (1, 120, 160)
    reset = env.reset()
    rollout = env.rollout(4)
    for features in (reset["features"], rollout["next", "features"], rollout["features"]):
        assert features.shape[-3:] == (64, 15, 20) and features.dtype == torch.float32
        assert not features.requires_grad and features.grad_fn is None
    # The reset features are the CNN of the reset frame (the transform ran on reset too).
    frame = WallApproachEnv()._reset()["depth_image"]
    expected = net.features(preprocess_depth(frame, net.config).unsqueeze(0))[0]
    torch.testing.assert_close(reset["features"], expected)
    # And the step features move as the wall comes nearer.
    assert not torch.equal(rollout["next", "features"][0], rollout["next", "features"][-1])


def test_features_are_frozen_under_a_downstream_optimiser(net):
    env = perceiving(WallApproachEnv(), net)
    transform = env.transform[-1]
    assert all(not p.requires_grad for p in transform.parameters())
    weights = {k: v.clone() for k, v in net.state_dict().items()}
    data = env.rollout(3)
    q_net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(64 * 15 * 20, 3))
    optimizer = torch.optim.SGD([*q_net.parameters(), *transform.parameters()], lr=10.0)
    env.train()  # a policy / env put in train mode must not unfreeze the CNN
    assert not transform.model.training
    for _ in range(2):
        loss = q_net(data["features"]).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert all(torch.equal(v, weights[k]) for k, v in net.state_dict().items())
    torch.testing.assert_close(transform(data.select("depth_image").clone())["features"], data["features"])


def test_the_cnn_moves_with_the_transform():
    net = PerceptionNet()
    transform = PerceptionTransform(net)
    assert {id(p) for p in net.parameters()} <= {id(p) for p in transform.parameters()}
    transform.to(torch.float64)  # no second device here; dtype goes the same way as device
    assert net.trunk[0].weight.dtype == torch.float64


def test_nan_frames_are_handled(net):
    env = perceiving(WallApproachEnv(nan_fraction=0.3), net)
    rollout = env.rollout(3)
    assert torch.isfinite(rollout["next", "features"]).all()
    depth = rollout["next", "depth_image"]
    assert depth.isfinite().all() and (depth == 0).float().mean() > 0.25  # holes -> "zero" policy


def test_wrong_frame_shape_is_a_clear_error(net):
    with pytest.raises(ValueError, match=r"'depth_image'.*\(\.\.\., 120, 160\).*got \(100, 100\)"):
        perceiving(WallApproachEnv(shape=(100, 100)), net).observation_spec
    td = TensorDict(depth=torch.zeros(3, 120, 100), batch_size=[3])
    with pytest.raises(ValueError, match=r"got \(3, 120, 100\)"):
        DepthPreprocess()(td)
    with pytest.raises(ValueError, match=r"\(\.\.\., 1, 120, 160\) \(DepthPreprocess output\), got \(3, 120, 160\)"):
        PerceptionTransform(net)(TensorDict(depth=torch.zeros(3, 120, 160), batch_size=[3]))


def test_any_leading_batch_shape(net):
    depth = torch.rand(2, 3, 1, 120, 160)
    features = PerceptionTransform(net)(TensorDict(depth=depth, batch_size=[2, 3]))["features"]
    assert features.shape == (2, 3, 64, 15, 20)
    torch.testing.assert_close(features[1, 2], net.features(depth[1, 2:3])[0])


def test_del_keys_drops_depth_from_data_and_spec(net):
    env = perceiving(WallApproachEnv(), net, del_keys=True)
    check_env_specs(env)
    assert "depth_image" not in env.observation_spec.keys()
    assert "depth_image" not in env.reset().keys() and "depth_image" not in env.rollout(2)["next"].keys()


def test_applied_as_a_module_it_gives_what_the_env_gives(net):
    """Outside an env (a replay-buffer transform, the worker layout's collector) the Compose
    is called as a module: the same features, and del_keys drops the depth there too."""
    env = perceiving(WallApproachEnv(), net, del_keys=True)
    frame = WallApproachEnv().reset()
    offline = env.transform(frame.clone())
    assert "depth_image" not in offline.keys()
    torch.testing.assert_close(offline["features"], env.reset()["features"])


def test_two_worker_parallel_env(net):
    base = ParallelEnv(2, functools.partial(WallApproachEnv, nan_fraction=0.05), mp_start_method="spawn")
    env = perceiving(base, net)
    try:
        check_env_specs(env)
        assert env.observation_spec["features"].shape == (2, 64, 15, 20)
        assert env.reset()["features"].shape == (2, 64, 15, 20)
        rollout = env.rollout(3)
        assert rollout["next", "features"].shape == (2, 3, 64, 15, 20)
        assert torch.isfinite(rollout["next", "features"]).all()
    finally:
        env.close()


def test_on_our_corridor_env_from_a_checkpoint(net, tmp_path):
    from torchrl_explore.envs import make_gym_env

    path = save_checkpoint(tmp_path / "perception.pt", net)
    env = TransformedEnv(make_gym_env("straight_corridor"), make_perception_transform(path))
    try:
        check_env_specs(env)
        rollout = env.rollout(3)
        assert env.reset()["features"].shape == (64, 15, 20)
        assert rollout["next", "features"].shape == (3, 64, 15, 20)
    finally:
        env.close()


def test_no_argument_without_shipped_weights_says_how_to_train(tmp_path, monkeypatch):
    monkeypatch.setattr(ckpt, "SHIPPED_PERCEPTION", tmp_path / "perception.pt")
    with pytest.raises(FileNotFoundError, match="torchrl-explore train-perception"):
        make_perception_transform()
    with pytest.raises(TypeError, match="PerceptionNet or a checkpoint path, got dict"):
        PerceptionTransform({})


def test_a_large_batch_is_mapped_in_chunks_as_one(net):
    """On a CPU the transform maps CPU_CHUNK frames at a time; the result is the whole batch's."""
    from torchrl_explore.transforms import CPU_CHUNK

    depth = torch.rand(3 * CPU_CHUNK + 1, 1, 120, 160)
    features = PerceptionTransform(net)(TensorDict(depth=depth, batch_size=[len(depth)]))["features"]
    torch.testing.assert_close(features, net.features(depth))
    empty = PerceptionTransform(net)(TensorDict(depth=depth[:0], batch_size=[0]))["features"]
    assert empty.shape == (0, 64, 15, 20)
