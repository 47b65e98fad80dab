"""Each private TorchRL API of torchrl_explore/compat.py against the installed TorchRL: an upgrade
that moves one fails here, by name."""

from __future__ import annotations

import functools

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import AsyncEnvPool, TransformedEnv

from torchrl_explore import compat
from torchrl_explore.control.prioritized import make_prioritized_sampler
from torchrl_explore.envs import CorridorEnv, make_gym_env
from torchrl_explore.transforms import DepthPreprocess


def test_apply_to_composite_maps_a_transform_over_the_composite_spec_keys():
    spec = Composite(depth=Bounded(0.0, 4.5, shape=(120, 160)), other=Bounded(0.0, 1.0, shape=(2,)))
    out = DepthPreprocess().transform_observation_spec(spec)  # decorated by compat.apply_to_composite
    assert out["depth"].shape == (1, 120, 160) and out["other"].shape == (2,)


def test_set_missing_tolerance_lets_a_transform_skip_a_missing_key():
    transform = DepthPreprocess()
    with compat.set_missing_tolerance(transform, True):
        assert "depth" not in transform._call(TensorDict({"x": torch.zeros(1)}, []))


def test_restore_writer_position_puts_the_next_write_at_the_cursor():
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(4), sampler=RandomSampler(), batch_size=2)
    buffer.extend(TensorDict({"x": torch.zeros(4, 1)}, [4]))
    compat.restore_writer_position(buffer.writer, cursor=1, write_count=9)
    buffer.extend(TensorDict({"x": torch.ones(1, 1)}, [1]))
    assert buffer.write_count == 10 and buffer.storage[1]["x"].item() == 1.0 and buffer.storage[0]["x"].item() == 0.0


def test_sampler_tree_keys_are_the_prioritized_samplers_trees():
    sampler = make_prioritized_sampler(8)
    state = sampler.state_dict()
    for key in compat.sampler_tree_keys:
        assert hasattr(sampler, key) and key in state


def test_gym_env_of_finds_the_corridor_env_inside_a_transformed_env():
    env = TransformedEnv(make_gym_env("straight_corridor"), DepthPreprocess())
    try:
        assert isinstance(compat.gym_env_of(env), CorridorEnv)
    finally:
        env.close()


def test_collector_carrier_is_what_the_policy_gets_next():
    from torchrl.collectors import Collector
    from torchrl.envs import LastAction

    env = TransformedEnv(make_gym_env("straight_corridor"), LastAction(out_keys=["last"], default=3))
    seen = []

    def policy(td):
        seen.append(td["last"].clone())
        return td.set("action", torch.tensor(2))

    collector = Collector(env, policy, frames_per_batch=2, total_frames=-1, trust_policy=True)
    try:
        next(iter(collector))
        carrier = compat.collector_carrier(collector)
        assert carrier["last"].item() == 2 and seen[-2:][0].item() == 3  # at rest first, then the last command
        carrier["last"] = torch.tensor(0)
        called = len(seen)
        next(iter(collector))
        assert seen[called].item() == 0  # refilled, it is what the policy gets next
    finally:
        collector.shutdown()


def test_multistep_window_is_the_transforms_last_frames_and_can_be_set():
    from torchrl.envs.transforms import MultiStepTransform

    def frame(t):
        return TensorDict({"x": torch.full((1, 1), float(t)), "next": {"reward": torch.ones(1, 1, 1),
                           "done": torch.zeros(1, 1, 1, dtype=torch.bool)}}, [1, 1])

    a, b = MultiStepTransform(2, 0.5), MultiStepTransform(2, 0.5)
    assert compat.multistep_window(a) is None
    for t in range(4):
        a.inv(frame(t))
    assert compat.multistep_window(a)["x"].flatten().tolist() == [2.0, 3.0]  # the last n_steps frames
    compat.set_multistep_window(b, compat.multistep_window(a).clone())
    assert (a.inv(frame(4)) == b.inv(frame(4))).all()


def test_pool_inboxes_and_processes_of_an_async_env_pool():
    pool = AsyncEnvPool([functools.partial(make_gym_env, "straight_corridor")] * 2, backend="multiprocessing",
                        exchange="shm", envs_per_worker=2)
    try:
        processes, inboxes = compat.pool_processes(pool), compat.pool_inboxes(pool)
        assert len(processes) == 1 and processes[0].is_alive()
        assert len(inboxes) == 1 and hasattr(inboxes[0], "full")
    finally:
        pool.shutdown()
