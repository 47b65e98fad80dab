"""Replay pieces written here: incremental checkpoints and the tensor-tree prioritised sampler."""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from torchrl_explore.control.prioritized import TensorPrioritizedSampler
from torchrl_explore.control.replay_checkpoint import ReplayDeltas


def _write(buffer, i):
    buffer.extend(TensorDict({"x": torch.full((1, 3), float(i)), "next": {"y": torch.full((1, 2), -float(i))}}, [1]))


def _buffer(capacity=50):
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=RandomSampler(), batch_size=4)


def test_deltas_rebuild_the_ring_buffer_exactly(tmp_path):
    live, deltas, record = _buffer(), ReplayDeltas(tmp_path), None
    for i in range(137):
        _write(live, i)
        if (i + 1) % 20 == 0:
            record = deltas.save(live, record)  # each delta from the previous checkpoint's record
            deltas.prune(set(record["deltas"]))
    # the newest checkpoint is at 120 writes; only the deltas covering writes 70..119 are kept
    assert record["deltas"] == ["delta_0000060_0000080.pt", "delta_0000080_0000100.pt", "delta_0000100_0000120.pt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == record["deltas"]
    truth = _buffer()
    for i in range(120):
        _write(truth, i)
    rebuilt = _buffer()
    deltas.load(rebuilt, record)
    slots = torch.arange(50)
    assert torch.equal(truth.storage[slots]["x"], rebuilt.storage[slots]["x"])
    assert truth.writer.state_dict() == rebuilt.writer.state_dict() and len(rebuilt) == 50
    torch.manual_seed(0)
    a = truth.sample()
    torch.manual_seed(0)
    assert torch.equal(a["next", "y"], rebuilt.sample()["next", "y"])


def test_an_orphan_delta_in_the_folder_is_not_counted(tmp_path):
    """A delta written by a run killed before its checkpoint was named lies in the folder; the
    next checkpoint's record is built from the previous record, so the orphan is not in it."""
    buffer, deltas = _buffer(), ReplayDeltas(tmp_path)
    for i in range(40):
        _write(buffer, i)
    first = deltas.save(buffer, None)  # writes 0..40
    for i in range(40, 45):
        _write(buffer, i)
    deltas.save(buffer, first)  # writes 40..45: then killed before latest named it
    resumed = _buffer()
    deltas.load(resumed, first)
    for i in range(40, 50):  # the resumed run goes on to another total
        _write(resumed, i)
    record = deltas.save(resumed, first)
    assert record["deltas"] == ["delta_0000000_0000040.pt", "delta_0000040_0000050.pt"]
    deltas.prune(set(record["deltas"]))
    assert sorted(p.name for p in tmp_path.iterdir()) == record["deltas"]
    rebuilt = _buffer()
    deltas.load(rebuilt, record)
    assert len(rebuilt) == 50 and torch.equal(rebuilt.storage[torch.arange(50)]["x"], resumed.storage[torch.arange(50)]["x"])


def test_missing_delta_is_a_clear_error(tmp_path):
    buffer, deltas = _buffer(), ReplayDeltas(tmp_path)
    for i in range(30):
        _write(buffer, i)
    record = deltas.save(buffer, None)
    (tmp_path / record["deltas"][0]).unlink()
    with pytest.raises(FileNotFoundError, match="cannot resume"):
        deltas.load(_buffer(), record)


def test_tensor_prioritized_sampler_follows_priorities_and_round_trips():
    sampler = TensorPrioritizedSampler(100, alpha=1.0, beta=0.4)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler, batch_size=4000)
    buffer.extend(TensorDict({"x": torch.arange(10.0)}, [10]))
    buffer.update_tensordict_priority(TensorDict({"index": torch.tensor([3]), "td_error": torch.tensor([10.0])}, [1]))
    counts = torch.bincount(buffer.sample()["x"].long(), minlength=10)
    assert counts[3] > 2000 and counts[torch.arange(10) != 3].max() < 400  # p3 = 10 of a total of 19
    blob = io.BytesIO()
    torch.save(sampler.state_dict(), blob)
    blob.seek(0)
    restored = TensorPrioritizedSampler(100, alpha=1.0, beta=0.4)
    restored.load_state_dict(torch.load(blob, weights_only=True))
    assert torch.equal(restored._sum_tree.values, sampler._sum_tree.values)


def test_a_delta_is_written_and_read_a_few_transitions_at_a_time(tmp_path, monkeypatch):
    """A checkpoint holds one piece of DELTA_FRAMES transitions in memory at a time, not a copy of
    the whole buffer: its delta is several files, and they rebuild the same buffer."""
    from torchrl_explore.control import replay_checkpoint

    monkeypatch.setattr(replay_checkpoint, "DELTA_FRAMES", 16)
    live, deltas = _buffer(), ReplayDeltas(tmp_path)
    for i in range(70):
        _write(live, i)
    record = deltas.save(live, None)  # writes 20..69 are live
    assert record["deltas"] == ["delta_0000020_0000036.pt", "delta_0000036_0000052.pt", "delta_0000052_0000068.pt",
                                "delta_0000068_0000070.pt"]
    for i in range(70, 75):
        _write(live, i)
    record = deltas.save(live, record)  # writes 25..74 live: the first file's 20..24 are skipped
    assert record["deltas"][0] == "delta_0000020_0000036.pt" and record["deltas"][-1] == "delta_0000070_0000075.pt"
    loaded = []
    real_load = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **k: loaded.append(a[0]) or real_load(*a, **k))
    rebuilt = _buffer()
    deltas.load(rebuilt, record)
    assert len(loaded) == len(record["deltas"])
    slots = torch.arange(50)
    assert torch.equal(rebuilt.storage[slots]["x"], live.storage[slots]["x"])
    assert rebuilt.writer.state_dict() == live.writer.state_dict()


def test_a_full_disk_is_a_clear_error_before_anything_is_written(tmp_path, monkeypatch, capsys):
    """torch.save on a full disk fails with "unexpected pos"; the check names the space instead,
    and the checkpoint already written stays as it was."""
    import shutil

    from torchrl_explore.control import replay_checkpoint
    from torchrl_explore.control.recipe import errors_as_exit

    buffer, deltas = _buffer(), ReplayDeltas(tmp_path)
    for i in range(10):
        _write(buffer, i)
    record = deltas.save(buffer, None)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    for i in range(10, 20):
        _write(buffer, i)
    need = buffer.storage[torch.arange(1)].bytes() * 10
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(replay_checkpoint.shutil, "disk_usage", lambda path: usage._replace(free=need // 2))
    with pytest.raises(OSError, match=r"not enough disk space for the replay checkpoint .* GB are free"):
        deltas.save(buffer, record)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    with pytest.raises(SystemExit) as stop, errors_as_exit("explorer.py"):  # a recipe: one line, no traceback
        deltas.save(buffer, record)
    assert stop.value.code == 1 and capsys.readouterr().err.startswith("explorer.py: error: not enough disk space")
    monkeypatch.setattr(replay_checkpoint.shutil, "disk_usage", lambda path: usage._replace(free=need * 2))
    assert deltas.save(buffer, record)["write_count"] == 20  # room enough: it writes


def test_a_record_whose_deltas_do_not_cover_the_buffer_is_a_clear_error(tmp_path):
    buffer, deltas = _buffer(), ReplayDeltas(tmp_path)
    for i in range(30):
        _write(buffer, i)
    first = deltas.save(buffer, None)
    for i in range(30, 40):
        _write(buffer, i)
    record = deltas.save(buffer, first)
    with pytest.raises(ValueError, match="covers .* of the 40 transitions"):
        deltas.load(_buffer(), {**record, "deltas": record["deltas"][1:]})


def _steps(t, robots=2, crash_at=None):
    """One frame per robot: observation t, reward 1 (-50 for robot 0's crash at ``crash_at``)."""
    crash = torch.tensor([[t == crash_at]] + [[False]] * (robots - 1))
    return TensorDict({
        "obs": torch.full((robots,), float(t)),
        "next": {"obs": torch.full((robots,), t + 1.0), "reward": torch.where(crash, -50.0, 1.0),
                 "terminated": crash, "truncated": torch.zeros(robots, 1, dtype=torch.bool), "done": crash},
    }, [robots])


def test_n_step_returns_sum_the_next_rewards_and_stop_at_a_crash():
    from torchrl_explore.control.replay import NStepReturns

    n_step, gamma = NStepReturns(3, 0.5), 0.5
    out = [n_step(_steps(t, crash_at=3)) for t in range(8)]
    assert out[:2] == [None, None]  # the first frames wait for their later rewards
    by_obs = {int(o["obs"][0]): o for o in out if o is not None}  # robot 0's transitions, by their state
    # s0: three rewards, then s3 (not terminal: bootstraps with gamma^3)
    assert by_obs[0]["next", "reward"][0].item() == 1 + gamma + gamma**2
    assert (by_obs[0]["next", "obs"][0].item(), by_obs[0]["steps_to_next_obs"][0].item()) == (3, 3)
    assert not by_obs[0]["next", "terminated"][0]
    # s2: its window runs into the crash of step 3: two rewards, the crash frame, terminal (no bootstrap)
    assert by_obs[2]["next", "reward"][0].item() == 1 + gamma * -50
    assert by_obs[2]["next", "obs"][0].item() == 4 and by_obs[2]["steps_to_next_obs"][0].item() == 2
    assert by_obs[2]["next", "terminated"][0] and by_obs[2]["next", "done"][0]
    # s4 is the next episode's first state: nothing of the crash in it
    assert by_obs[4]["next", "reward"][0].item() == 1 + gamma + gamma**2 and not by_obs[4]["next", "terminated"][0]
    # robot 1 never crashes: every window is three steps
    assert all(o["steps_to_next_obs"][1].item() == 3 for o in out if o is not None)
    # a batch of another size (a run's last, cut one) is not stored
    assert n_step(_steps(8, robots=1)) is None


def test_n_step_returns_of_one_tensordict_written_in_place_are_those_of_copies():
    """The collector hands out the same tensordict every batch (``return_same_td``), writing the
    next batch into it: the window must hold copies. It once held the first frame itself, so the
    run's first transition got the second frame's state."""
    from torchrl_explore.control.replay import NStepReturns

    same, copies = NStepReturns(3, 0.5), NStepReturns(3, 0.5)
    shared = _steps(0)
    for t in range(6):
        shared.update_(_steps(t, crash_at=3))
        a, b = same(shared), copies(_steps(t, crash_at=3))
        assert (a is None) == (b is None) and (a is None or (a == b).all())
        if t == 3:  # the first output
            assert a["obs"].tolist() == [0.0, 0.0]  # the first transition is the first frame's


def test_n_step_window_saved_and_loaded_gives_the_same_transitions():
    """A checkpoint's window (its last frames) put into a new NStepReturns: the transitions that
    follow are those of the one that never stopped."""
    from torchrl_explore.control.replay import NStepReturns

    for stop in (1, 2, 5):  # before the window is full, just full, long after
        going, resumed = NStepReturns(3, 0.5), NStepReturns(3, 0.5)
        for t in range(stop):
            going(_steps(t, crash_at=3))
        state = going.state_dict()
        buffer = io.BytesIO()
        torch.save(state, buffer)
        buffer.seek(0)
        resumed.load_state_dict(torch.load(buffer, weights_only=True))
        for t in range(stop, 9):
            a, b = going(_steps(t, crash_at=3)), resumed(_steps(t, crash_at=3))
            assert (a is None) == (b is None) and (a is None or (a == b).all()), (stop, t)


def test_n_step_targets_are_what_the_dqn_loss_bootstraps_from():
    """TorchRL's TD(0) estimator raises gamma to ``steps_to_next_obs``: y = R + gamma^k max Q(s')."""
    from torchrl_explore.control.config import preset
    from torchrl_explore.control.loss import make_loss
    from torchrl_explore.control.network import make_actor
    from torchrl_explore.control.replay import NStepReturns

    config = preset("paper", n_steps=3)
    torch.manual_seed(0)
    actor = make_actor((8, 8, 8))
    loss_module, _ = make_loss(actor, config)
    n_step = NStepReturns(config.n_steps, config.gamma)
    out = None
    for t in range(6):
        frames = _steps(t, crash_at=3)
        g = torch.Generator().manual_seed(t)
        frames["features"] = torch.rand(2, 64, 15, 20, generator=g)
        frames["next", "features"] = torch.rand(2, 64, 15, 20, generator=torch.Generator().manual_seed(t + 1))
        frames["action"] = torch.tensor([1, 1])
        ready = n_step(frames.exclude("obs", ("next", "obs")))
        out = ready if ready is not None else out
    target = loss_module.value_estimator.value_estimate(out.clone())
    net = actor.module[0].module
    with torch.no_grad():
        bootstrap = net(out["next", "features"]).max(-1, keepdim=True).values
    k = out["steps_to_next_obs"].float().reshape(-1, 1)
    expected = out["next", "reward"] + config.gamma**k * (~out["next", "terminated"]).float() * bootstrap
    assert torch.allclose(target, expected, atol=1e-5)
    assert out["steps_to_next_obs"].tolist() != [1, 1]  # multi-step indeed
