"""The run folder's plots, the layout of the paper's Figs. 4-6: loss, Q-values of the fixed state
set and test scores per iteration, one run or several seeds together, and the test episodes'
trajectories over the world map."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from ..maps import Figure, save_figure, world_figure
from .checkpointer import load_tests
from .run_folder import read_config, read_metrics, read_worlds


def plot_run(run_dir: str | os.PathLike) -> list[str]:
    """Write the run's PNG plots (the layout of the paper's Figs. 4-6, plus trajectories).

    ``loss.png`` (batch loss per iteration, Fig. 4), ``q_values.png`` (mean Q of the fixed state
    set per command, Fig. 5), ``test_scores.png`` (greedy test episodes, Fig. 6) and
    ``trajectories.png`` (the newest test episodes over the world map). Returns the paths.
    """
    run = Path(run_dir)
    metrics = read_metrics(run)
    if not metrics:
        raise FileNotFoundError(f"{run} has no metrics to plot (metrics/scalars/ is empty or missing)")
    written = []

    def figure(name: str, title: str, xlabel: str, ylabel: str, series: list[tuple[str, str]]):
        present = [(key, label) for key, label in series if key in metrics]
        if not present:
            return
        fig = Figure(figsize=(7, 3.6))
        ax = fig.add_subplot()
        for key, label in present:
            steps, values = metrics[key]
            ax.plot(steps, values, lw=0.8 if len(steps) > 200 else 1.5, marker=None if len(steps) > 50 else "o",
                    label=label)
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(present) > 1:
            ax.legend()
        fig.tight_layout()
        save_figure(fig, run / name)
        written.append(str(run / name))

    figure("loss.png", "Batch loss (cf. Fig. 4)", "iteration", "loss", [("train/loss", "loss")])
    figure("q_values.png", "Mean Q-value of the evaluation states (cf. Fig. 5)", "iteration", "Q",
           [("eval/q_left", "left"), ("eval/q_forward", "forward"), ("eval/q_right", "right")])
    figure("test_scores.png", "Greedy test episodes, mean score (cf. Fig. 6)", "iteration", "score",
           [("eval/test_score", "mean score")])
    tests = load_tests(run)
    worlds = read_worlds(run)
    if tests and len(worlds) == 1 and not isinstance(worlds[0], str):  # one map to draw them on
        world = worlds[0]
        last = tests[-1]
        episodes = last["episodes"]
        fig = world_figure(world, [e["trajectory"] for e in episodes],
                           [f"score {e['score']:.0f}, {e['steps']} steps, {e['cause']}" for e in episodes],
                           title=f"{world.name}: test episodes at iteration {last['iteration']}")
        save_figure(fig, run / "trajectories.png")
        written.append(str(run / "trajectories.png"))
    return written


PAPER_TEST_SCORES = {
    "straight_corridor": (-20.0, "paper: reached the end (~30 steps)"),
    "circular_corridor": (80.0, "paper, best: one lap (~130 steps), then a crash"),
}
"""The scores Tai & Liu (2016) report for their Fig. 6, by world (the obstacle world never converged)."""


def plot_seeds(run_dirs: Sequence[str | os.PathLike], out_dir: str | os.PathLike, label: str | None = None) -> list[str]:
    """Figs. 4-6 over several runs (seeds) of one setting, each seed thin and their mean bold.

    ``seeds_loss.png`` (batch loss, a 100-iteration moving mean), ``seeds_q_values.png`` (mean
    Q of each command over the evaluation states, with 1/(1-gamma): the Q-value of an episode that
    never ends under the paper's +1 reward) and ``seeds_test_scores.png`` (greedy test score, with
    the paper's reported score of that world dashed). Returns the paths written.
    """
    import numpy as np

    runs = [Path(r) for r in run_dirs]
    metrics = [read_metrics(r) for r in runs]
    for run, m in zip(runs, metrics):
        if not m:
            raise FileNotFoundError(f"{run} has no metrics to plot (metrics/scalars/ is empty or missing)")
    configs = [read_config(r) for r in runs]
    world, gamma = configs[0]["world"], configs[0]["dqn"]["gamma"]
    reward = configs[0]["dqn"]["env"].get("reward", "paper")
    label = label or f"{world}, {len(runs)} seeds"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def seed_lines(ax, key, color, name, smooth=1):
        series = [m[key] for m in metrics if key in m]
        if not series:
            return
        n = min(len(s[0]) for s in series)
        steps = np.asarray(series[0][0][:n])
        values = np.asarray([s[1][:n] for s in series])
        if smooth > 1 and n > smooth:
            kernel = np.ones(smooth) / smooth
            values = np.asarray([np.convolve(v, kernel, mode="valid") for v in values])
            steps = steps[smooth - 1:]
        for v in values:
            ax.plot(steps, v, color=color, lw=0.6, alpha=0.35)
        ax.plot(steps, values.mean(0), color=color, lw=1.8, label=f"{name} (mean of {len(values)})")

    written = []

    def finish(fig, ax, name, title, ylabel):
        ax.set_title(f"{title}: {label}", fontsize=10)
        ax.set_xlabel("iteration")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        save_figure(fig, out / name)
        written.append(str(out / name))

    fig = Figure(figsize=(7, 3.6))
    ax = fig.add_subplot()
    seed_lines(ax, "train/loss", "#444444", "batch loss, 100-iteration mean", smooth=100)
    ax.set_yscale("log")
    finish(fig, ax, "seeds_loss.png", "Batch loss (cf. Fig. 4)", "loss")

    fig = Figure(figsize=(7, 3.6))
    ax = fig.add_subplot()
    for command, color in (("left", "#3a7bd5"), ("forward", "#2e9e44"), ("right", "#d5793a")):
        seed_lines(ax, f"eval/q_{command}", color, command)
    loops = all(not isinstance(w, str) and w.loop for w in read_worlds(runs[0]))
    if reward == "paper" and loops:  # an open corridor always ends: no run can approach it
        ax.axhline(1 / (1 - gamma), color="k", ls=":", lw=1, label=f"1/(1-γ) = {1 / (1 - gamma):.2f}: never ends")
    finish(fig, ax, "seeds_q_values.png", "Mean Q of the evaluation states (cf. Fig. 5)", "Q")

    fig = Figure(figsize=(7, 3.6))
    ax = fig.add_subplot()
    seed_lines(ax, "eval/test_score", "#7a3ad5", "greedy test score")
    if world in PAPER_TEST_SCORES:
        score, text = PAPER_TEST_SCORES[world]
        ax.axhline(score, color="#c0583f", ls="--", lw=1.2, label=text)
    finish(fig, ax, "seeds_test_scores.png", "Greedy test episodes, mean score (cf. Fig. 6)", "score")
    return written
