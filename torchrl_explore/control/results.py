"""The results table: many policy files, evaluated greedily, summarised over seeds.

Policies are grouped by file name with a trailing ``-s<seed>`` removed, so
``circular_corridor-tuned-s0.pt`` .. ``-s2.pt`` form one row "circular_corridor-tuned" whose
numbers are the mean ± standard deviation over the seeds of each seed's mean over its episodes.
With no worlds given each policy is evaluated on the world it was trained on (the README's results
table); with worlds given, on each of them (the generalisation matrix).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections import Counter
from pathlib import Path

from ..batched.evaluation import run_batched_episodes
from ..fileio import write_text
from ..worlds import RANDOM_WORLDS
from ..worlds.world import builtin_worlds, load_world
from .evaluation import CIRCLING, GOAL, TRACE_COLUMNS, Episode, evaluate_policy, outcome
from .run_folder import RunFolderError, read_policy_payload
from .shipped import policy_path
from .shield import ShieldConfig


def policy_group(path: str | os.PathLike) -> str:
    """``runs/x/circular_corridor-tuned-s2.pt`` -> ``circular_corridor-tuned``; a run's
    ``RUN/policy.pt`` is named by its run folder, its ``RUN/policy_best.pt`` so plus " (best)"."""
    path = Path(path)
    stem = path.parent.name if path.stem in ("policy", "policy_best") else path.stem
    group = re.sub(r"-s(eed)?\d+$", "", stem)
    return f"{group} (best)" if path.stem == "policy_best" else group


def own_world(policy: str | os.PathLike) -> str:
    """The world a policy was trained on, when it is one this package can build again."""
    world = read_policy_payload(policy)["world"]
    if world in builtin_worlds() or world == RANDOM_WORLDS:
        return world
    raise RunFolderError(f"{policy} was trained on {world!r}, which is not a built-in world: name the "
                         f"world file(s) to evaluate on with --world")


def evaluate_many(policies: list, worlds: list | None = None, episodes: int = 5, max_steps: int = 1000,
                  seed: int = 0, start: str = "jitter", progress: bool = True,
                  plot_dir: str | os.PathLike | None = None, depth_noise: str | None = None,
                  backend: str = "pybullet", trace_dir: str | os.PathLike | None = None,
                  shield: ShieldConfig | bool = True) -> list[dict]:
    """One :func:`evaluate_policy` report per (policy, world), each with its policy's ``group``.

    ``policies`` are policy files or names of shipped policies (:func:`~.shipped.policy_path`).
    With ``plot_dir``, each (policy, world) also gets ``<policy>-<world>.png``: the episodes'
    trajectories over the map (not for "random", whose map changes every episode).
    ``depth_noise`` ("kinect" or None) corrupts every frame the policies see. ``backend``:
    "pybullet" (the reference) or "batched" (all episodes of a policy and world at once on the
    batched backend; its starts are its own generator's, not the pybullet env's for the seed).
    With ``trace_dir``, each (policy, world) also gets ``<policy>-<world>.csv``: a row of
    :data:`~.evaluation.TRACE_COLUMNS` per step of every episode (its first column ``episode``).
    ``shield``: as :func:`~.evaluation.evaluate_policy`'s (``True``: each file's own, if any).
    """
    if backend not in ("pybullet", "batched"):
        raise ValueError(f"backend must be pybullet or batched, got {backend!r}")
    run_episodes = run_batched_episodes if backend == "batched" else None
    policies = [policy_path(p) for p in policies]
    labels = file_labels(policies)
    reports = []
    for policy in policies:
        for world in worlds or [own_world(policy)]:
            draw = plot_dir is not None and world != RANDOM_WORLDS
            report = evaluate_policy(policy, world, episodes, max_steps, seed, start, progress, trajectories=draw,
                                     depth_noise=depth_noise, run_episodes=run_episodes, trace=trace_dir is not None,
                                     shield=shield)
            report["backend"] = backend
            report["group"] = policy_group(policy)
            if world == RANDOM_WORLDS:  # a new world each episode: name the row by the generator
                report["world"] = RANDOM_WORLDS
            if draw:
                _draw_episodes(report, load_world(world), Path(plot_dir) / f"{labels[policy]}-{report['world']}.png")
            if trace_dir is not None:
                _write_trace(report, Path(trace_dir) / f"{labels[policy]}-{report['world']}.csv")
            reports.append(report)
    return reports


def file_labels(policies: list) -> dict:
    """Each policy's name in the files of ``--plot`` and ``--trace``: its file name's stem, or,
    where two policies share one (``runs/a/policy.pt``, ``runs/b/policy.pt``), its path from the
    policies' common folder (``a-policy``), so that no policy's files overwrite another's."""
    paths = {policy: Path(policy).resolve() for policy in policies}
    if len({path.stem for path in paths.values()}) == len(set(paths.values())):
        return {policy: path.stem for policy, path in paths.items()}
    common = Path(os.path.commonpath([path.parent for path in paths.values()]))
    return {policy: "-".join(path.relative_to(common).with_suffix("").parts) for policy, path in paths.items()}


def _draw_episodes(report: dict, world, path: Path) -> None:
    from ..maps import save_figure, world_figure

    labels = [f"{e['steps']} steps, {e['outcome']}" for e in report["episodes"]]
    fig = world_figure(world, report.pop("trajectories"), labels,
                       title=f"{report['group']} on {world.name}: score {report['mean_score']:.0f}")
    save_figure(fig, path)
    report["picture"] = str(path)


def _write_trace(report: dict, path: Path) -> None:
    """The report's traces as one CSV (atomically); the report keeps the file's name instead."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(("episode", *TRACE_COLUMNS))
    for episode, rows in enumerate(report.pop("traces")):
        writer.writerows((episode, *(round(v, 4) if isinstance(v, float) else v for v in row)) for row in rows)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, out.getvalue())
    report["trace"] = str(path)


def summarise(reports: list[dict]) -> list[dict]:
    """Rows (group, world): seeds, and mean ± std over seeds of score, steps, laps, the share of
    episodes that met the goal (:func:`~torchrl_explore.control.evaluation.outcome`: survived
    without circling on loops, reached the end on open routes), how many circled, and how the
    others ended. A group driven through a shield is named "<group> + shield"."""
    rows: dict[tuple[str, str], list[dict]] = {}
    for report in reports:
        noise = report.get("depth_noise")
        world = report["world"] + (f" ({noise} noise)" if noise else "")
        group = report["group"] + (" + shield" if report.get("shield") else "")
        rows.setdefault((group, world), []).append(report)
    table = []
    for (group, world), seeds in rows.items():
        def stat(of):
            values = [sum(of(e) for e in r["episodes"]) / len(r["episodes"]) for r in seeds]
            mean = sum(values) / len(values)
            return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))

        loop = seeds[0]["loop"]
        outcomes = [outcome(Episode.from_summary(e)) for r in seeds for e in r["episodes"]]
        table.append({
            "group": group, "world": world, "seeds": len(seeds), "loop": loop,
            "max_steps": seeds[0]["max_steps"],
            "score": stat(lambda e: e["score"]), "steps": stat(lambda e: e["steps"]),
            "laps": stat(lambda e: e["laps"]),
            "goal": (outcomes.count(GOAL), len(outcomes)),
            "circling": outcomes.count(CIRCLING),
            "goal_name": "survived" if loop else "reached end",
            "failures": _failures([o for o in outcomes if o != GOAL]),
        })
    return table


def goal_interval(goals: int, episodes: int, z: float = 1.96) -> tuple[float, float]:
    """The 95% Wilson score interval of the chance that an episode meets the goal, from ``goals``
    of ``episodes``: 5 episodes that all meet it say only that the chance is over 57%, and
    3 of 5 that it lies between 23% and 88%, so two rows of a few episodes seldom differ by more
    than their draws. (Wilson's rather than the normal approximation's: it stays inside [0, 1]
    and is not zero-width at 0 or all goals.)"""
    if episodes < 1:
        raise ValueError(f"goal_interval needs at least one episode, got {episodes}")
    p, z2 = goals / episodes, z * z / episodes
    centre = (p + z2 / 2) / (1 + z2)
    half = z * math.sqrt(p * (1 - p) / episodes + z2 / (4 * episodes)) / (1 + z2)
    return max(centre - half, 0.0), min(centre + half, 1.0)


def _failures(outcomes: list[str]) -> str:
    """How the episodes that missed the goal ended, most common first: "3 min_depth, 1 circling"
    (circling: survived the time limit with too little route progress; stuck: the robot stopped
    moving; time_limit on an open route: it wandered without reaching the end)."""
    causes = Counter(outcomes)
    return ", ".join(f"{n} {c}" for c, n in causes.most_common()) or "none"


def markdown_table(rows: list[dict]) -> str:
    """The summary as a Markdown table (what the README's results section shows)."""
    lines = ["| policy | world | seeds | score | steps | laps | goal | circling | failures |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cell = lambda s, d=0: f"{s[0]:.{d}f} ± {s[1]:.{d}f}"  # noqa: E731
        low, high = goal_interval(*r["goal"])
        goal = (f"{r['goal'][0]}/{r['goal'][1]} {r['goal_name']}"
                + (f" {r['max_steps']} steps, no circling" if r["loop"] else "") + f" (95%: {low:.0%}-{high:.0%})")
        lines.append(f"| {r['group']} | {r['world']} | {r['seeds']} | {cell(r['score'])} | {cell(r['steps'])} "
                     f"| {cell(r['laps'], 1)} | {goal} | {r['circling']} | {r['failures']} |")
    return "\n".join(lines)


__all__ = ["evaluate_many", "file_labels", "goal_interval", "markdown_table", "own_world", "policy_group", "summarise"]
