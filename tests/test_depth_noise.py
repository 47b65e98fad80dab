"""The Kinect noise model at evaluation: it changes what the policy sees, the same way per seed."""

from __future__ import annotations

import numpy as np
import torch

from torchrl_explore.control.evaluation import run_episode
from torchrl_explore.envs import CorridorEnv
from torchrl_explore.perception.depth_noise import DEPTH_NOISE, FrameNoise
from torchrl_explore.teleop import Expert


def test_frame_noise_changes_frames_keeps_holes_and_repeats_per_seed():
    frame = np.full((120, 160), 3.0, dtype=np.float32)
    frame[0, :4] = 0.0  # no reading
    kinect = DEPTH_NOISE["kinect"]
    a, b, c = FrameNoise(kinect, 7)(frame), FrameNoise(kinect, 7)(frame), FrameNoise(kinect, 8)(frame)
    assert a.dtype == np.float32 and a.shape == frame.shape and frame[1:].min() == 3.0  # the input is untouched
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert (a[0, :4] == 0).all()
    readings = a[a > 0]
    assert 0 < (a == 0).mean() <= kinect.missing_max and abs(readings.std() - 0.014) < 0.002  # sigma(3 m)


class _Recorder:
    """The expert, steering from the true pose, recording the frames it is shown."""

    def __init__(self, env):
        self.env, self.expert, self.frames = env, Expert(env.world), []

    def __call__(self, depth):
        self.frames.append(depth)
        return self.expert.act(self.env.sim.pose())


def test_evaluation_episodes_see_noisy_frames_deterministically():
    env = CorridorEnv("circular_corridor", start="jitter", max_episode_steps=8)
    runs = {}
    for name, noise in (("exact", None), ("kinect", "kinect"), ("again", "kinect")):
        policy = _Recorder(env)
        episode = run_episode(env, policy, 8, seed=3, depth_noise=DEPTH_NOISE.get(noise))
        runs[name] = (episode, torch.as_tensor(np.stack(policy.frames)))
    env.close()
    exact, kinect, again = runs["exact"][1], runs["kinect"][1], runs["again"][1]
    # The env's rules read the exact frames (a hole is no reading, not an obstacle at 0 m).
    assert runs["kinect"][0].cause == "time_limit"
    assert runs["kinect"][0].trajectory == runs["exact"][0].trajectory  # the expert drives the same path
    assert not torch.equal(kinect, exact) and (kinect == 0).any() and not (exact == 0).any()
    assert torch.equal(kinect, again) and runs["kinect"][0] == runs["again"][0]


def test_batched_evaluation_sees_noisy_frames_deterministically(monkeypatch):
    """``evaluate --backend batched --depth-noise kinect``: the policy's frames are corrupted, the
    same way for the same seed, and the env's rules still read the exact frames."""
    from torchrl_explore.batched import evaluation as batched
    from torchrl_explore.control.evaluation import GreedyPolicy
    from torchrl_explore.control.run_folder import load_policy
    from torchrl_explore.control.shipped import policy_path

    perception, actor, _ = load_policy(policy_path("circular_corridor"))
    policy, real, seen = GreedyPolicy(perception, actor), batched.greedy_outputs, []

    def spy(policy, depth, *args):
        seen.append(depth.clone())
        return real(policy, depth, *args)

    monkeypatch.setattr(batched, "greedy_outputs", spy)
    runs = {}
    for name, noise in (("exact", None), ("kinect", "kinect"), ("again", "kinect")):
        seen.clear()
        episodes = batched.run_batched_episodes(policy, "circular_corridor", 3, 8, seed=3,
                                                depth_noise=DEPTH_NOISE.get(noise))
        runs[name] = (episodes, torch.stack(seen))
    exact, kinect, again = runs["exact"][1], runs["kinect"][1], runs["again"][1]
    assert all(e.cause == "time_limit" for e in runs["kinect"][0])  # a hole is no reading, not a wall at 0 m
    assert not (exact == 0).any() and (kinect == 0).any() and not torch.equal(kinect[0], exact[0])
    assert torch.equal(kinect, again) and runs["kinect"][0] == runs["again"][0]
