"""``torchrl-explore train-perception``: train the CNN on teleop recordings, save weights + plot.

The top-level CLI wires it as::

    p = sub.add_parser("train-perception", help="train the perception CNN on teleop recordings")
    add_train_perception_arguments(p)
    p.set_defaults(func=train_perception_main)
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .checkpoint import save_checkpoint
from .train import TrainConfig, plot_training, train_perception

_DEFAULTS = TrainConfig()


def add_train_perception_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``train-perception`` options to ``parser``; defaults are :class:`TrainConfig`'s."""
    parser.add_argument("--data", nargs="+", required=True, metavar="F.mcap",
                        help="teleop recordings (torchrl-explore teleop / dataset import)")
    parser.add_argument("--out", default="perception.pt", help="checkpoint to write")
    parser.add_argument("--plot", default=None,
                        help="learning curves + confusion matrix PNG (default: OUT with _training.png)")
    parser.add_argument("--epochs", type=int, default=_DEFAULTS.epochs, help="at most this many epochs")
    parser.add_argument("--patience", type=int, default=_DEFAULTS.patience,
                        help="early stop after this many epochs without a better validation accuracy")
    parser.add_argument("--batch-size", type=int, default=_DEFAULTS.batch_size)
    parser.add_argument("--lr", type=float, default=_DEFAULTS.lr, help="Adam learning rate")
    parser.add_argument("--val-fraction", type=float, default=_DEFAULTS.val_fraction,
                        help="share of episodes held out for validation")
    parser.add_argument("--balance-classes", action="store_true",
                        help="weight the loss by inverse class frequency (more turn recall, less accuracy)")
    parser.add_argument("--mirror-symmetric", action="store_true",
                        help="left-right symmetric conv kernels: a mirrored frame's features are the mirrored "
                             "features (for the explorer's mirror_symmetric control network)")
    parser.add_argument("--seed", type=int, default=_DEFAULTS.seed)
    parser.add_argument("--device", default=_DEFAULTS.device, help="cpu, cuda, ...")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def train_perception_main(args: argparse.Namespace) -> dict:
    """Read ``args.data``, train, write ``args.out`` and the plot, print a one-line summary.

    Args:
        args: parsed by a parser set up with :func:`add_train_perception_arguments`.

    Returns:
        The summary: ``out``, ``plot``, ``frames``, ``episodes``, ``val_accuracy``,
        ``best_epoch``, ``epochs``, ``confusion``.

    Raises:
        DatasetError: if a recording cannot be read (a ``ValueError``).
        ValueError: if the recordings hold fewer than two episodes.
    """
    from ..datasets import TeleopDataset

    config = TrainConfig(
        epochs=args.epochs, patience=args.patience, batch_size=args.batch_size, lr=args.lr,
        val_fraction=args.val_fraction, seed=args.seed, device=args.device, balance_classes=args.balance_classes,
        mirror_symmetric=args.mirror_symmetric,
        progress=not args.no_progress,
    )
    # Keep holes as NaN: the CNN's own preprocessing (PerceptionConfig.invalid) decides what
    # they become, the same way at training time and inside the env transform.
    data = TeleopDataset(args.data, invalid_depth=math.nan)
    result = train_perception(data.frames, data.labels, data.episodes, config)
    info = {
        **result.info(),
        "data": [str(p) for p in data.paths],
        "frames": len(data),
        "label_counts": data.label_counts(),
        "worlds": sorted({name for m in data.metadata if isinstance(m, dict) for name in m.get("worlds", {})}),
    }
    out = save_checkpoint(args.out, result.model, info=info)
    plot = Path(args.plot) if args.plot else out.with_name(f"{out.stem}_training.png")
    plot_training(result, plot)
    summary = {
        "out": str(out), "plot": str(plot), "frames": len(data),
        "episodes": len(result.train_episodes) + len(result.val_episodes),
        "val_accuracy": result.val_accuracy, "best_epoch": result.best_epoch,
        "epochs": len(result.history), "confusion": result.confusion.tolist(),
    }
    print(f"train-perception: validation accuracy {result.val_accuracy:.1%} on {len(result.val_episodes)} "
          f"held-out episode(s) (best epoch {result.best_epoch} of {len(result.history)}, {len(data)} frames); "
          f"wrote {out} and {plot}")
    return summary


def add_evaluate_perception_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``evaluate-perception`` options to ``parser``."""
    parser.add_argument("--checkpoint", default=None, help="perception checkpoint (default: the shipped weights)")
    parser.add_argument("--data", nargs="+", required=True, metavar="F.mcap", help="labelled recordings")
    parser.add_argument("--json", help="write the report here")


def evaluate_perception_main(args: argparse.Namespace) -> dict:
    """Accuracy, per-command recall and confusion matrix of a checkpoint on recordings it did not
    train on; prints them and returns the report."""
    import json

    from ..datasets import TeleopDataset
    from ..fileio import write_text
    from .checkpoint import load_checkpoint, shipped_checkpoint
    from .model import COMMANDS
    from .train import evaluate

    path = args.checkpoint or shipped_checkpoint()
    data = TeleopDataset(args.data, invalid_depth=math.nan)
    _, accuracy, confusion = evaluate(load_checkpoint(path), data.frames, data.labels)
    recall = {c: (confusion[i, i] / max(confusion[i].sum(), 1)).item() for i, c in enumerate(COMMANDS)}
    majority = (confusion.sum(1).max() / confusion.sum()).item()
    report = {"checkpoint": str(path), "data": [str(p) for p in data.paths], "frames": len(data),
              "accuracy": accuracy, "majority_class_accuracy": majority, "recall": recall,
              "confusion": confusion.tolist()}
    print(f"evaluate-perception: accuracy {accuracy:.1%} on {len(data)} frames (always-forward: {majority:.1%}); "
          "recall " + ", ".join(f"{c} {r:.1%}" for c, r in recall.items()))
    if args.json:
        write_text(args.json, json.dumps(report, indent=2))
    return report
