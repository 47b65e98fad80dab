"""``dataset info``: what a recording holds, read by streaming (frames are not kept)."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .bag_folder import bag_storage_files
from .messages import LABEL_NAMES, Topics
from .reader import RecordingReader


def dataset_info(paths: str | os.PathLike | Sequence[str | os.PathLike], topics: Topics = Topics()) -> dict:
    """Summarise recordings.

    Args:
        paths: one ``.mcap`` file or several.
        topics: topic names to read.

    Returns:
        ``{"files": [...], "total": {...}}``. Each file: ``path``, ``bytes``, ``complete``,
        ``frames``, ``duration_s`` (first to last frame), ``labels`` (name -> count), ``episodes``,
        ``ends`` (episode end -> count), ``worlds``, ``labeller``, ``package_version``, ``topics``
        (topic -> {type, count}). The total sums frames, labels and episodes.

    Raises:
        DatasetError: a file cannot be read (a truncated one warns and is summarised as read).
    """
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    files = [_file_info(Path(p), topics) for p in paths]
    labels = Counter()
    for f in files:
        labels.update(f["labels"])
    total = {"files": len(files), "frames": sum(f["frames"] for f in files),
             "episodes": sum(f["episodes"] for f in files), "duration_s": sum(f["duration_s"] for f in files),
             "labels": {name: labels[name] for name in LABEL_NAMES}}
    return {"files": files, "total": total}


def _file_info(path: Path, topics: Topics) -> dict:
    reader = RecordingReader(path, topics)
    labels, first, last, episodes = Counter(), None, None, set()
    for sample in reader:
        labels[LABEL_NAMES[sample.label]] += 1
        first = sample.stamp_ns if first is None else first
        last = sample.stamp_ns
        episodes.add(sample.episode)
    meta = reader.metadata
    return {
        "path": str(path), "bytes": sum(f.stat().st_size for f in bag_storage_files(path)), "complete": reader.complete,
        "frames": sum(labels.values()), "duration_s": round((last - first) / 1e9, 3),
        "labels": {name: labels[name] for name in LABEL_NAMES}, "episodes": len(episodes),
        "ends": dict(Counter(r["end"] for r in reader.episode_records)),
        "worlds": sorted({r["world"] for r in reader.episode_records if r.get("world")}),
        "labeller": meta.get("labeller", {}).get("kind"), "package_version": meta.get("package_version"),
        "topics": {t: {"type": kind, "count": n} for t, (kind, n) in reader.topic_info.items()},
    }


def format_dataset_info(info: dict) -> str:
    """The text ``torchrl-explore dataset info`` prints: a block per file, then a total line."""
    lines = []
    for f in info["files"]:
        shares = ", ".join(f"{name} {n} ({n / max(f['frames'], 1):.0%})" for name, n in f["labels"].items())
        lines += [f"{f['path']}: {f['frames']} frames, {f['duration_s']:.1f} s, {f['episodes']} episode(s), "
                  f"{f['bytes'] / 1e6:.2f} MB" + ("" if f["complete"] else " (TRUNCATED: prefix read)"),
                  f"  labels: {shares}",
                  f"  labeller: {f['labeller']}, worlds: {', '.join(f['worlds']) or '-'}, "
                  f"episode ends: {f['ends'] or '-'}, written by torchrl_explore {f['package_version']}"]
        lines += [f"  {topic:28s} {t['type']:26s} {t['count']:7d}" for topic, t in f["topics"].items()]
    t = info["total"]
    lines.append(f"total: {t['files']} file(s), {t['frames']} frames, {t['episodes']} episode(s), "
                 f"{t['duration_s']:.1f} s, labels {t['labels']}")
    return "\n".join(lines)



def strip_figure(path: str | os.PathLike, per_label: int = 3, topics: Topics = Topics()):
    """A strip of depth frames with their labels: ``per_label`` frames of each command, spread
    evenly over the recording, in time order. Reads the whole file (meant for samples).

    Returns:
        A matplotlib ``Figure`` (save it with :func:`torchrl_explore.maps.save_figure`).
    """
    from ..maps import Figure  # the project's matplotlib set-up (Agg backend)
    from .reader import read_recording

    rec = read_recording(path, topics)
    worlds = {}
    for r in rec.episode_records:
        worlds.update({i: r.get("world") for i in range(r["first_frame"], r["first_frame"] + r["frames"])})
    chosen = []
    for label in range(len(LABEL_NAMES)):
        frames = np.flatnonzero(rec.labels == label)
        quantiles = ((np.arange(per_label) + 0.5) / per_label * len(frames)).astype(int)
        chosen += frames[quantiles].tolist() if len(frames) else []
    chosen.sort()
    fig = Figure(figsize=(2.0 * len(chosen), 2.1))
    for k, i in enumerate(chosen):
        ax = fig.add_subplot(1, len(chosen), k + 1)
        ax.imshow(rec.frames[i], cmap="viridis_r", vmin=0, vmax=4.5)
        seconds = (rec.stamps[i] - rec.stamps[0]) / 1e9
        ax.set_title(f"{LABEL_NAMES[rec.labels[i]].upper()}\n{worlds.get(i) or ''} t={seconds:.0f}s", fontsize=7)
        ax.set_axis_off()
    fig.suptitle(f"{Path(path).name}: depth (near = yellow, 0-4.5 m) and the expert's command", fontsize=8)
    fig.tight_layout()
    return fig


__all__ = ["dataset_info", "format_dataset_info", "strip_figure"]
