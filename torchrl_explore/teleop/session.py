"""A teleop session: a labeller drives the env and every step is recorded to MCAP.

Each recorded step is the observation the labeller saw and the command it chose for it (then
executed); the frame after a crash has no command and is not recorded. Episodes restart on
termination or truncation; each world of a multi-world session gets an equal share of the steps.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import Counter
from dataclasses import asdict
from typing import IO, Protocol

import numpy as np
from tqdm import tqdm

from ..datasets.messages import LABEL_NAMES
from ..datasets.recorder import DEFAULT_CHUNK_SIZE, Recorder
from ..commands import TURN_SIGN
from ..envs.corridor_env import CorridorEnv, EnvConfig
from ..worlds import RANDOM_WORLDS, world_specs
from ..sim import CameraConfig, RobotConfig, SimConfig
from ..worlds import World
from .expert import Expert, ExpertConfig
from .keyboard import HELP, KeyboardLabeller, KeyReader

LABELLERS = ("expert", "keyboard")
#: Episode ends that are not crashes.
NON_CRASH_ENDS = ("time_limit", "recording_end", "quit")


class Labeller(Protocol):
    """Chooses the command for the current observation; None stops the session."""

    name: str

    def act(self, obs: dict, info: dict) -> int | None: ...


class ExpertLabeller:
    """The privileged :class:`Expert` as a labeller (it steers from ``info["pose"]``).

    Args:
        world: the world whose route it follows.
        config: its pure-pursuit settings and label noise.
        seed: seeds its label noise.
    """

    name = "expert"

    def __init__(self, world: World, config: ExpertConfig, seed: int):
        self.expert = Expert(world, config, seed)

    def act(self, obs: dict, info: dict) -> int:
        return self.expert.act(info["pose"])


def run_teleop(worlds: str | os.PathLike | list, labeller: str = "expert", steps: int = 1000,
               out: str | os.PathLike = "teleop.mcap", seed: int = 0, *,
               expert: ExpertConfig = ExpertConfig(), env: EnvConfig = EnvConfig(),
               keys: IO | int | None = None, status: IO | None = sys.stderr,
               chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = True, drive_noise: float = 0.0) -> dict:
    """Drive ``worlds`` with a labeller for ``steps`` steps, recording every step to ``out``.

    Args:
        worlds: a world (built-in name, file path or :class:`World`) or a list of them; the steps
            are shared equally, in order.
        labeller: ``"expert"`` (privileged route follower) or ``"keyboard"`` (a person; see
            :mod:`.keyboard`), which may end the session early with ``q``.
        steps: recorded steps in all (the recording holds this many labelled frames).
        out: the ``.mcap`` file to write.
        seed: seeds the first reset of world ``i`` with ``seed + i`` and the expert's label noise.
        expert: the expert's settings (ignored by the keyboard labeller).
        env: episode rules and start poses (e.g. ``EnvConfig(start="route")`` for varied starts).
        keys: where keyboard keys come from (default stdin).
        status: where the keyboard status line goes.
        chunk_size: MCAP chunk size, bytes (see :class:`~torchrl_explore.datasets.Recorder`).
        progress: show a tqdm bar (the keyboard labeller shows its status line instead).
        drive_noise: probability that the robot executes a random other command than the label
            (DAgger-style): the recording then also holds off-centre and mis-headed frames, each
            labelled with the command the labeller chose for it. ``/cmd_vel`` is what ran.

    Returns:
        A summary: ``out``, ``frames``, ``episodes``, ``crashes``, ``ends`` (episode end -> count),
        ``labels`` (name -> count), ``worlds``, ``quit``.
    """
    if labeller not in LABELLERS:
        raise ValueError(f"labeller must be one of {LABELLERS}, got {labeller!r}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if not 0.0 <= drive_noise < 1.0:
        raise ValueError(f"drive_noise must be in [0, 1), got {drive_noise}")
    noise = np.random.default_rng(seed)
    worlds = world_specs(worlds)
    robot, camera, sim = RobotConfig(), CameraConfig(), SimConfig()
    shares = [steps // len(worlds) + (i < steps % len(worlds)) for i in range(len(worlds))]
    described = ({"kind": "keyboard", "keys": HELP} if labeller == "keyboard" else
                 {"kind": "expert", **asdict(expert), "seed": f"{seed} + world index"})
    # "random" worlds are drawn per episode; each episode record then carries its world.
    metadata = {"worlds": {_name(w): None if w == RANDOM_WORLDS else w.to_dict() for w in worlds}, "robot": asdict(robot), "camera": camera.to_dict(),
                "sim": asdict(sim), "env": asdict(env), "labeller": described, "seed": seed, "steps": steps}
    labels, ends = Counter(), Counter()
    period_ns = round(sim.control_period * 1e9)
    start_ns = time.time_ns()
    quit_ = False
    with contextlib.ExitStack() as stack:
        keyboard = None
        if labeller == "keyboard":
            keyboard = KeyboardLabeller(stack.enter_context(KeyReader(keys)), status)
        bar = stack.enter_context(tqdm(total=steps, desc=f"teleop ({labeller})", unit="step",
                                       disable=not progress or keyboard is not None))
        rec = stack.enter_context(Recorder(out, metadata, chunk_size=chunk_size))
        for i, (world, share) in enumerate(zip(worlds, shares)):
            corridor = CorridorEnv(world, env, robot, camera, sim)
            driver = keyboard or ExpertLabeller(corridor.world, expert, seed + i)
            quit_ = _drive(corridor, driver, share, seed + i, rec,
                           start_ns + rec.frames * period_ns, period_ns, labels, ends, bar, drive_noise, noise)
            if quit_:
                break
    summary = {"out": str(out), "frames": sum(labels.values()), "episodes": sum(ends.values()),
               "crashes": sum(n for end, n in ends.items() if end not in NON_CRASH_ENDS), "ends": dict(ends),
               "labels": {name: labels[name] for name in LABEL_NAMES}, "worlds": [_name(w) for w in worlds],
               "quit": quit_}
    print(f"teleop: {summary['frames']} frames, {summary['episodes']} episode(s), {summary['crashes']} crash(es), "
          f"labels {summary['labels']}; wrote {out}")
    return summary


def _name(world: World | str) -> str:
    return world if world == RANDOM_WORLDS else world.name


def _drive(env: CorridorEnv, driver: Labeller, steps: int, seed: int, rec: Recorder, stamp: int, period_ns: int,
           labels: Counter, ends: Counter, bar, drive_noise: float, noise: np.random.Generator) -> bool:
    """Run ``steps`` recorded steps of one world; True when the labeller quit."""
    robot = env.robot_config

    def new_episode(**reset):
        obs, info = env.reset(**reset)
        if isinstance(driver, ExpertLabeller):
            driver.expert.set_world(env.world)
        return obs, info

    def end(cause: str, **extra) -> int:
        world = {"world_map": env.world.to_dict()} if env.varying_world else {}
        return rec.end_episode(env.world.name, cause, **extra, **world)

    try:
        obs, info = new_episode(seed=seed)
        for _ in range(steps):
            action = driver.act(obs, info)
            if action is None:
                ends["quit"] += end("quit")
                return True
            executed = action
            if drive_noise and noise.random() < drive_noise:
                executed = int(noise.choice([a for a in range(len(LABEL_NAMES)) if a != action]))
            rec.write(stamp, obs["depth"], action, robot.linear_speed, TURN_SIGN[executed] * robot.angular_speed,
                      info["pose"])
            stamp += period_ns
            labels[LABEL_NAMES[action]] += 1
            bar.update()
            obs, _, terminated, truncated, info = env.step(executed)
            if terminated or truncated:
                ends[info["cause"]] += end(info["cause"], laps=info["laps"], distance=round(info["distance"], 3))
                obs, info = new_episode()
        ends["recording_end"] += end("recording_end")
        return False
    finally:
        env.close()


__all__ = ["LABELLERS", "ExpertLabeller", "Labeller", "run_teleop"]
