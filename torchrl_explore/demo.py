"""A short expert drive that shows the simulator works: trajectory PNG, depth strip and summary."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from tqdm import tqdm

from .commands import COMMANDS
from .envs import CorridorEnv
from .fileio import write_text
from .maps import save_figure, world_figure
from .teleop import Expert


def demo_drive(world: str | os.PathLike, out: str | os.PathLike, steps: int = 300, seed: int = 0) -> dict:
    """Drive the expert for ``steps`` steps (restarting after a crash) and write pictures.

    Writes ``trajectory.png`` (top-down map with the path), ``depth.png`` (a strip of depth frames
    with the commands) and ``summary.json`` into ``out``. Returns the summary.
    """
    out = Path(out)
    env = CorridorEnv(world)
    expert = Expert(env.world)
    try:
        obs, info = env.reset(seed=seed)
        trajectories, trail, frames, episodes = [], [tuple(info["pose"][:2])], [], []
        for t in tqdm(range(steps), desc=f"demo {env.world.name}", unit="step"):
            action = expert.act(info["pose"])
            if t % max(steps // 6, 1) == 0 and len(frames) < 6:
                frames.append((obs["depth"], COMMANDS[action], t))
            obs, _, terminated, truncated, info = env.step(action)
            trail.append(tuple(info["pose"][:2]))
            if terminated or truncated:
                episodes.append({"steps": len(trail) - 1, "cause": info["cause"], "laps": info["laps"]})
                trajectories.append(trail)
                obs, info = env.reset()
                trail = [tuple(info["pose"][:2])]
        trajectories.append(trail)
        episodes.append({"steps": len(trail) - 1, "cause": "running", "laps": info["laps"]})
    finally:
        env.close()
    save_figure(world_figure(env.world, trajectories, [f"episode {i + 1}" for i in range(len(trajectories))],
                             title=f"{env.world.name}: expert drive, {steps} steps"), out / "trajectory.png")
    save_figure(_depth_strip(frames), out / "depth.png")
    summary = {"world": env.world.name, "steps": steps, "seed": seed, "episodes": episodes}
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    print(f"demo: {env.world.name}, {steps} steps, {len(episodes)} episode(s), "
          f"laps {sum(e['laps'] for e in episodes)}; wrote {out}/trajectory.png, depth.png, summary.json")
    return summary


def _depth_strip(frames) -> Figure:
    fig = Figure(figsize=(2.2 * max(len(frames), 1), 2.2))
    for i, (depth, label, t) in enumerate(frames):
        ax = fig.add_subplot(1, len(frames), i + 1)
        ax.imshow(np.asarray(depth), cmap="viridis", vmin=0, vmax=4.5)
        ax.set_title(f"t={t}: {label}", fontsize=8)
        ax.set_axis_off()
    fig.tight_layout()
    return fig


__all__ = ["demo_drive"]
