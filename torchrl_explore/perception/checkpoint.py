"""Perception checkpoints: plain-type dict + state_dict, written atomically, read with ``weights_only``.

A checkpoint is::

    {"format": "torchrl_explore.perception", "version": 1,
     "config": PerceptionConfig.to_dict(), "state_dict": {...},
     "info": {...}  # provenance and training metrics, plain types only}

Nothing is pickled beyond what ``torch.load(weights_only=True)`` accepts, so loading a file from
elsewhere cannot run code.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import torch

from ..fileio import atomic_path
from .model import PerceptionConfig, PerceptionNet

FORMAT = "torchrl_explore.perception"
"""Value of the ``format`` key that marks a perception checkpoint."""
VERSION = 1
"""Checkpoint layout version; bumped when the layout changes."""

SHIPPED_PERCEPTION = Path(__file__).resolve().parents[1] / "data" / "perception.pt"
"""``torchrl_explore/data/perception.pt``, package data (so an installed wheel has it too, beside
the shipped policies): the trained weights ``make_perception_transform()`` loads. The one place
that knows this path."""

SHIPPED_SYMMETRIC_PERCEPTION = SHIPPED_PERCEPTION.with_name("perception_symmetric.pt")
"""``torchrl_explore/data/perception_symmetric.pt``, package data: weights trained with
``train-perception --mirror-symmetric`` (every kernel its own mirror image), which a mirror-symmetric
control network needs (``DQNConfig.mirror_symmetric``, on in the ``explorer`` preset); recipes take
them when no ``--perception`` is given. Trained on 50,000 expert frames of random worlds (README,
The explorer)."""


class CheckpointError(ValueError):
    """A file that is not a usable perception checkpoint; the message names the file and why."""


def save_checkpoint(path: str | os.PathLike, model: PerceptionNet, info: dict | None = None) -> Path:
    """Write ``model`` (weights + config) to ``path`` atomically (temp file, then ``os.replace``).

    A crash mid-write leaves the previous file intact rather than a truncated one.

    Args:
        path: destination ``.pt`` file; its folder is created if needed.
        model: the network to save.
        info: provenance / metrics to keep beside the weights (plain types: str, int, float,
            bool, None, lists and dicts of them), e.g. validation accuracy and dataset files.

    Returns:
        The path written.
    """
    with atomic_path(path) as tmp:
        torch.save(checkpoint_payload(model, info), tmp)
    return Path(path)


def without_subnormals(state_dict: dict) -> dict:
    """``state_dict`` with every subnormal float weight (0 < |w| < the smallest normal float) set to 0.

    Adam leaves some weights of filters that stopped learning near 1e-42; a CPU computes with such
    numbers in microcode, many times slower (README, Perception CNN). Zero changes no output by
    more than 1e-38.
    """
    copy = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in state_dict.items()}
    flush_subnormals_(copy.values())
    return copy


def flush_subnormals_(tensors) -> None:
    """Set, in place, every subnormal entry of the float ``tensors`` to 0: what the training loop
    does to the weights and Adam's running moments after each step, so that it never computes with
    them (the same numbers :func:`without_subnormals` removes from a finished checkpoint)."""
    with torch.no_grad():
        for t in tensors:
            if isinstance(t, torch.Tensor) and t.is_floating_point():
                t.masked_fill_(_subnormal(t), 0.0)


def _subnormal(v: torch.Tensor) -> torch.Tensor:
    return (v != 0) & (v.abs() < torch.finfo(v.dtype).tiny)


def checkpoint_payload(model: PerceptionNet, info: dict | None = None) -> dict:
    """The dict a checkpoint file holds (policy files embed it too); see :func:`save_checkpoint`."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "config": model.config.to_dict(),
        "state_dict": without_subnormals({k: v.detach().cpu() for k, v in model.state_dict().items()}),
        "info": {"torch": str(torch.__version__), **(info or {})},
    }


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The raw checkpoint dict of ``path``, validated; see the module docstring for its keys.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: if the file is truncated, not a torch file, holds objects that
            ``weights_only`` refuses, or is not a perception checkpoint of this version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"perception checkpoint {path} does not exist")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
        raise CheckpointError(f"{path} is not a readable perception checkpoint: {load_failure_reason(e)}") from e
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != FORMAT:
        found = (f"keys {sorted(map(str, checkpoint))[:8]}" if isinstance(checkpoint, dict)
                 else f"a {type(checkpoint).__name__}")
        raise CheckpointError(
            f"{path} is not a perception checkpoint: expected a dict with format={FORMAT!r}, "
            f"found {found}"
        )
    if checkpoint.get("version") != VERSION:
        raise CheckpointError(
            f"{path} is perception checkpoint version {checkpoint.get('version')!r}; "
            f"this code reads version {VERSION}"
        )
    return checkpoint


def load_failure_reason(error: Exception) -> str:
    """One line saying why ``torch.load(weights_only=True)`` failed (its own message is a page
    that suggests ``weights_only=False``, which we never want a user to do on an unknown file);
    for every torch file the package reads: perception checkpoints, policy files, run checkpoints."""
    message = str(error)
    refused = re.search(r"Unsupported global: GLOBAL (\S+)", message)
    if refused:
        return f"it holds a pickled {refused.group(1)}, which weights-only loading refuses"
    if "Weights only load failed" in message or "invalid load key" in message:
        return "not a torch checkpoint file"
    if "central directory" in message or isinstance(error, EOFError):
        return "the file is truncated or corrupt"
    first = message.strip().splitlines()[0] if message.strip() else type(error).__name__
    return first[:200]


def load_checkpoint(path: str | os.PathLike) -> PerceptionNet:
    """The network saved in ``path``, on CPU, in eval mode.

    The architecture is rebuilt from the checkpoint's own config, so a checkpoint of another
    architecture loads as that architecture; weights that do not fit the config are an error.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: naming the file and the mismatch (bad config, missing / unexpected /
            mis-shaped tensors) instead of a raw ``load_state_dict`` traceback.
    """
    return model_from_checkpoint(read_checkpoint(path), path)


def model_from_checkpoint(checkpoint: dict, path: str | os.PathLike) -> PerceptionNet:
    """The network of an already read checkpoint dict (e.g. one embedded in a policy file).

    Args:
        checkpoint: the dict :func:`read_checkpoint` returns.
        path: the file it came from, for error messages.

    Raises:
        CheckpointError: as :func:`load_checkpoint`.
    """
    try:
        config = PerceptionConfig.from_dict(checkpoint["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad perception config: {e}") from e
    model = PerceptionNet(config)
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    state_dict = checkpoint.get("state_dict")
    if not isinstance(state_dict, dict):
        raise CheckpointError(f"{path}: 'state_dict' is missing or not a dict")
    found = {k: tuple(v.shape) for k, v in state_dict.items() if isinstance(v, torch.Tensor)}
    problems = [f"missing {k} {s}" for k, s in expected.items() if k not in found]
    problems += [f"unexpected {k}" for k in state_dict if k not in expected]
    problems += [
        f"{k}: checkpoint {found[k]} vs architecture {s}"
        for k, s in expected.items()
        if k in found and found[k] != s
    ]
    if problems:
        raise CheckpointError(
            f"{path}: weights do not match the architecture {config}: " + "; ".join(problems)
        )
    model.load_state_dict(without_subnormals(state_dict))  # files written before saving flushed them
    return model.eval()


def shipped_checkpoint() -> Path:
    """Path of the shipped perception weights.

    Raises:
        FileNotFoundError: if they have not been trained / installed yet, saying how to make them.
    """
    if not SHIPPED_PERCEPTION.is_file():
        raise FileNotFoundError(
            f"no shipped perception weights at {SHIPPED_PERCEPTION}. Train some with "
            "`torchrl-explore train-perception --data F.mcap ... --out perception.pt` and pass "
            "that file, or copy it to that path."
        )
    return SHIPPED_PERCEPTION
