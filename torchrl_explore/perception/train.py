"""Supervised training of the perception CNN on teleop labels (the paper's first stage).

Frames are held out by episode, never by frame: consecutive frames of one episode are nearly
identical, so a frame-level split would measure memorisation. On request the classes are
balanced in the loss (the expert drives forward most of the time). Each batch is augmented the
way a depth sensor errs (range-dependent noise, missing pixels) plus a mirror with the turn
label swapped.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn
from tqdm.auto import tqdm

from ..commands import MIRRORED
from ..fileio import atomic_path
from .checkpoint import flush_subnormals_
from .depth_noise import KinectNoise
from .model import COMMANDS, PerceptionConfig, PerceptionNet, preprocess_depth, symmetrize_kernels_


@dataclass
class TrainConfig:
    """Supervised training settings; ``model`` is saved with the weights, the rest in ``info``."""

    epochs: int = 40
    """Upper bound on passes over the training frames; early stopping usually ends sooner."""
    batch_size: int = 64
    """Frames per gradient step."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: float = 1e-4
    """Adam L2 penalty; the 19,200-input fully connected layer overfits small datasets without it."""
    val_fraction: float = 0.2
    """Share of the episodes (not frames) held out for validation; at least one episode each side."""
    patience: int = 6
    """Stop after this many epochs without a better validation accuracy; the best epoch's weights
    are kept."""
    noise_scale: float = KinectNoise.scale
    """Multiplier of the Kinect v1 axial noise model sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m
    (Nguyen, Izadi & Lovell 2012) added to valid pixels; 0 disables it (:class:`KinectNoise`)."""
    missing_max: float = KinectNoise.missing_max
    """Each training frame loses a fraction, drawn uniformly in [0, missing_max], of its pixels
    (set to 0, "no reading"), as a Kinect does on edges and dark or shiny surfaces."""
    balance_classes: bool = False
    """Weight the loss by inverse class frequency, so each command counts as much as the others.
    It trades plain accuracy for recall of the rare turns; off (the default), the network
    optimises plain accuracy (forward dominates expert data)."""
    flip_prob: float = 0.5
    """Probability of mirroring a frame left-right and swapping its label (left <-> right): a
    mirrored corridor calls for the mirrored command."""
    mirror_symmetric: bool = False
    """Keep every conv kernel equal to its left-right mirror (projected after each step,
    :func:`~.model.symmetrize_kernels_`): the features of a mirrored frame are then exactly the
    mirrored features, which a left-right symmetric control network needs (``DQNConfig.mirror_symmetric``)."""
    seed: int = 0
    """Seeds the split, the initial weights, batching and augmentation (the global RNG is
    restored afterwards)."""
    device: str = "cpu"
    """Where the network trains; the returned model is on CPU."""
    progress: bool = True
    """Show a tqdm progress bar."""
    model: PerceptionConfig = field(default_factory=PerceptionConfig)
    """Architecture and preprocessing of the network to train."""


@dataclass
class TrainResult:
    """What :func:`train_perception` returns.

    Attributes:
        model: the network at its best validation epoch, on CPU, in eval mode.
        history: one dict per epoch: epoch, train_loss, train_accuracy (augmented batches),
            val_loss, val_accuracy.
        confusion: (3, 3) int64 validation counts at the best epoch; rows true label, columns
            predicted (0 left, 1 forward, 2 right).
        best_epoch: epoch (1-based) whose weights ``model`` holds.
        val_accuracy: validation accuracy of ``model``.
        train_episodes: episode ids trained on.
        val_episodes: episode ids held out.
        config: the settings used.
    """

    model: PerceptionNet
    history: list[dict]
    confusion: torch.Tensor
    best_epoch: int
    val_accuracy: float
    train_episodes: list[int]
    val_episodes: list[int]
    config: TrainConfig

    def info(self) -> dict:
        """Plain-type summary to store in the checkpoint's ``info``."""
        settings = asdict(self.config)
        del settings["model"]  # the checkpoint stores it as its config
        return {
            "val_accuracy": self.val_accuracy,
            "best_epoch": self.best_epoch,
            "confusion": self.confusion.tolist(),
            "train_episodes": self.train_episodes,
            "val_episodes": self.val_episodes,
            "train_config": settings,
            "history": self.history,
        }


def split_by_episode(
    episodes: torch.Tensor, val_fraction: float, seed: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame indices (train, validation) with whole episodes on each side.

    Args:
        episodes: (N,) int64 episode id of each frame.
        val_fraction: share of episodes to hold out, rounded to at least one episode and at
            most all but one.
        seed: which episodes are held out.

    Raises:
        ValueError: if there are fewer than two episodes or ``val_fraction`` is not in (0, 1).
    """
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    ids = torch.unique(episodes)
    if len(ids) < 2:
        raise ValueError(
            f"need at least 2 episodes to hold one out for validation, got {ids.tolist()}"
        )
    g = torch.Generator().manual_seed(seed)
    ids = ids[torch.randperm(len(ids), generator=g)]
    n_val = min(max(1, round(val_fraction * len(ids))), len(ids) - 1)
    is_val = torch.isin(episodes, ids[:n_val])
    return torch.nonzero(~is_val).squeeze(1), torch.nonzero(is_val).squeeze(1)


def augment(
    depth: torch.Tensor, labels: torch.Tensor, config: TrainConfig, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sensor-like corruption of a batch of metric frames, and mirroring with label swap.

    Args:
        depth: (B, H, W) metres; not modified.
        labels: (B,) commands; 0 and 2 swap where a frame is mirrored.
        config: ``noise_scale``, ``missing_max`` and ``flip_prob``.
        generator: random source, for reproducible training.

    Returns:
        The augmented (depth, labels).
    """
    depth = KinectNoise(config.noise_scale, config.missing_max).corrupt(depth, generator)
    if config.flip_prob > 0:
        flip = torch.rand(depth.shape[0], generator=generator, device=depth.device) < config.flip_prob
        depth = torch.where(flip[:, None, None], depth.flip(-1), depth)
        labels = torch.where(flip, torch.as_tensor(MIRRORED, device=labels.device)[labels], labels)
    return depth, labels


def _check_inputs(frames, labels, episodes, model_config: PerceptionConfig) -> None:
    n = frames.shape[0] if frames.dim() else 0
    if frames.dim() != 3 or tuple(frames.shape[1:]) != model_config.frame_shape:
        raise ValueError(
            f"frames must be (N, {model_config.height}, {model_config.width}) metres, "
            f"got {tuple(frames.shape)}"
        )
    for name, t in (("labels", labels), ("episodes", episodes)):
        if t.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},) like frames, got {tuple(t.shape)}")
        if t.dtype.is_floating_point:
            raise ValueError(f"{name} must be an integer tensor, got {t.dtype}")
    bad = labels[(labels < 0) | (labels >= len(COMMANDS))]
    if bad.numel():
        raise ValueError(f"labels must be in 0..{len(COMMANDS) - 1} {COMMANDS}, found {bad.unique().tolist()}")


@torch.no_grad()
def evaluate(
    model: PerceptionNet, frames: torch.Tensor, labels: torch.Tensor, batch_size: int = 256
) -> tuple[float, float, torch.Tensor]:
    """Unweighted mean cross-entropy, accuracy and (3, 3) confusion matrix of ``model``.

    Args:
        model: evaluated in eval mode (dropout off) on its own device.
        frames: (N, H, W) metres, unaugmented.
        labels: (N,) true commands.
        batch_size: frames per forward pass.
    """
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    loss_sum, confusion = 0.0, torch.zeros(len(COMMANDS), len(COMMANDS), dtype=torch.int64)
    for start in range(0, len(labels), batch_size):
        x = preprocess_depth(frames[start : start + batch_size].to(device), model.config)
        y = labels[start : start + batch_size].to(device)
        logits = model(x)
        loss_sum += nn.functional.cross_entropy(logits, y, reduction="sum").item()
        pred = logits.argmax(-1)
        confusion += torch.bincount(
            (y * len(COMMANDS) + pred).cpu(), minlength=len(COMMANDS) ** 2
        ).view(len(COMMANDS), len(COMMANDS))
    model.train(was_training)
    n = max(len(labels), 1)
    return loss_sum / n, confusion.diagonal().sum().item() / n, confusion


def train_perception(
    frames: torch.Tensor,
    labels: torch.Tensor,
    episodes: torch.Tensor,
    config: TrainConfig = TrainConfig(),
) -> TrainResult:
    """Train the perception CNN to predict the teleop command from a depth frame.

    Args:
        frames: (N, 120, 160) float32 depth in metres (raw: holes as 0 or NaN are fine).
        labels: (N,) int64 commands, 0 left, 1 forward, 2 right.
        episodes: (N,) int64 episode id of each frame; validation holds out whole episodes.
        config: training settings and the architecture to train.

    Returns:
        The best-validation-accuracy model, its history and confusion matrix.

    Raises:
        ValueError: on inconsistent shapes, labels out of range, or fewer than two episodes.
    """
    _check_inputs(frames, labels, episodes, config.model)
    train_idx, val_idx = split_by_episode(episodes, config.val_fraction, config.seed)
    train_labels = labels[train_idx]  # frames are indexed per batch: no copy of the whole set
    val_frames, val_labels = frames[val_idx], labels[val_idx]
    device = torch.device(config.device)

    # Inverse-frequency class weights: each command counts as much as the others in the loss.
    counts = torch.bincount(train_labels, minlength=len(COMMANDS)).double()
    weights = torch.where(counts > 0, counts.sum() / (len(COMMANDS) * counts), 0.0).float()
    criterion = nn.CrossEntropyLoss(weight=weights.to(device) if config.balance_classes else None)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        g = torch.Generator().manual_seed(config.seed)
        model = PerceptionNet(config.model).to(device)
        if config.mirror_symmetric:
            symmetrize_kernels_(model)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        n_batches = math.ceil(len(train_idx) / config.batch_size)
        history: list[dict] = []
        best = (-1.0, 0, None, None)  # accuracy, epoch, state_dict, confusion
        bar = tqdm(total=config.epochs * n_batches, unit="batch", disable=not config.progress,
                   desc="train-perception")
        for epoch in range(1, config.epochs + 1):
            model.train()
            loss_sum, correct = 0.0, 0
            for batch in torch.randperm(len(train_idx), generator=g).split(config.batch_size):
                depth, y = augment(frames[train_idx[batch]], train_labels[batch], config, g)
                logits = model(preprocess_depth(depth.to(device), config.model))
                loss = criterion(logits, y.to(device))
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                # Adam drives the weights of filters that stopped learning, and their moments,
                # towards 0; a CPU computes with subnormal floats in microcode, many times slower
                # (README, Perception CNN): flushed, they change nothing above 1e-38.
                flush_subnormals_([*model.parameters(), *(v for st in optimizer.state.values() for v in st.values())])
                if config.mirror_symmetric:
                    symmetrize_kernels_(model)
                loss_sum += loss.item() * len(batch)
                correct += (logits.argmax(-1).cpu() == y).sum().item()
                bar.update()
            val_loss, val_acc, confusion = evaluate(model, val_frames, val_labels)
            history.append({
                "epoch": epoch,
                "train_loss": loss_sum / len(train_idx),
                "train_accuracy": correct / len(train_idx),
                "val_loss": val_loss,
                "val_accuracy": val_acc,
            })
            bar.set_postfix(val_acc=f"{val_acc:.3f}", best=f"{max(best[0], val_acc):.3f}")
            if val_acc > best[0]:
                best = (val_acc, epoch, copy.deepcopy(model.state_dict()), confusion)
            elif epoch - best[1] >= config.patience:
                break
        bar.close()

    val_acc, best_epoch, state_dict, confusion = best
    model.load_state_dict(state_dict)
    return TrainResult(
        model=model.cpu().eval(),
        history=history,
        confusion=confusion,
        best_epoch=best_epoch,
        val_accuracy=val_acc,
        train_episodes=torch.unique(episodes[train_idx]).tolist(),
        val_episodes=torch.unique(episodes[val_idx]).tolist(),
        config=config,
    )


def plot_training(result: TrainResult, path: str | os.PathLike) -> Path:
    """PNG of the learning curves (loss, accuracy per epoch) and the validation confusion matrix.

    Args:
        result: what :func:`train_perception` returned.
        path: the PNG to write (atomically); its folder is created if needed.

    Returns:
        The path written.
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state, works headless

    epochs = [h["epoch"] for h in result.history]
    fig = Figure(figsize=(13, 4), layout="constrained")
    ax_loss, ax_acc, ax_cm = fig.subplots(1, 3)
    for ax, key, title in ((ax_loss, "loss", "cross-entropy"), (ax_acc, "accuracy", "accuracy")):
        ax.plot(epochs, [h[f"train_{key}"] for h in result.history], label="train (augmented)")
        ax.plot(epochs, [h[f"val_{key}"] for h in result.history], label="validation")
        ax.axvline(result.best_epoch, color="grey", linestyle=":", label=f"best epoch {result.best_epoch}")
        if key == "accuracy":
            ax.axhline(1 / len(COMMANDS), color="red", linestyle="--", linewidth=0.8, label="chance")
        ax.set_xlabel("epoch")
        ax.set_title(title)
        ax.legend()
    cm = result.confusion.numpy()
    ax_cm.imshow(cm, cmap="Blues")
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax_cm.text(j, i, str(cm[i, j]), ha="center", va="center",
                       color="white" if cm[i, j] > cm.max() / 2 else "black")
    ax_cm.set_xticks(range(len(COMMANDS)), COMMANDS)
    ax_cm.set_yticks(range(len(COMMANDS)), COMMANDS)
    ax_cm.set_xlabel("predicted")
    ax_cm.set_ylabel("expert")
    ax_cm.set_title(f"validation, accuracy {result.val_accuracy:.1%}")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return Path(path)
