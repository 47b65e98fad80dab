"""TorchRL transforms that turn a depth observation into the frozen CNN's feature maps.

They need nothing from this project's simulator: any TorchRL env whose observation has a
``(..., 120, 160)`` metric depth entry can use them. The usual way is the Compose the CNN was
trained with::

    from torchrl.envs import GymEnv, TransformedEnv
    from torchrl_explore.transforms import make_perception_transform

    env = TransformedEnv(
        GymEnv("torchrl_explore/StraightCorridor-v0", categorical_action_encoding=True),
        make_perception_transform("perception.pt"),  # or () for the shipped weights
    )
    env.reset()["features"].shape  # torch.Size([64, 15, 20])

On someone else's env, name its depth key (and keep its other keys untouched)::

    env = TransformedEnv(their_env, make_perception_transform("perception.pt", in_key="depth_image"))

On a batched env put the CNN on the outer env, so that it runs once on the whole batch::

    env = TransformedEnv(ParallelEnv(4, make_env), make_perception_transform("perception.pt"))

A memory of earlier frames, for a control network that reads them (``history`` 3 x 64 x 3 x 4:
the features 8, 16 and 24 steps back, averaged over 5 x 5 cells)::

    env = TransformedEnv(their_env, Compose(make_perception_transform(), make_history_transform((8, 16, 24))))
"""

from __future__ import annotations

import os

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import CatFrames, Compose, Transform, UnsqueezeTransform

from .checks import is_whole
from .compat import apply_to_composite, set_missing_tolerance
from .perception.checkpoint import load_checkpoint, shipped_checkpoint
from .perception.model import PerceptionConfig, PerceptionNet, preprocess_depth

__all__ = ["DepthPreprocess", "PerceptionTransform", "PoolFeatures", "SelectFrames", "make_history_transform",
           "make_perception_transform", "pool_features"]


def _check_trailing_shape(who: str, keys, shape: torch.Size, expected: tuple[int, ...], hint: str) -> None:
    """Raise naming the transform, its key(s), the expected and the actual shape."""
    if tuple(shape[-len(expected):]) != expected or len(shape) < len(expected):
        keys = [keys] if isinstance(keys, (str, tuple)) else list(keys)
        named = f"'{keys[0]}'" if len(keys) == 1 else f"each of {keys}"
        raise ValueError(
            f"{who}: {named} must have shape (..., {', '.join(map(str, expected))}){hint}, "
            f"got {tuple(shape)}"
        )


class _AlsoOnReset(Transform):
    """A transform that maps the frames of a reset as it maps a step's (TorchRL's ``Transform``
    passes reset outputs through unchanged)."""

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        with set_missing_tolerance(self, True):
            return self._call(tensordict_reset)


class DepthPreprocess(_AlsoOnReset):
    """Metric depth ``(..., H, W)`` -> CNN input ``(..., 1, H, W)`` float32 in [0, 1].

    Pixels without a reading (NaN, inf, 0, negative) become the config's ``invalid`` value
    (``"zero"``: 0.0, or ``"max_range"``: 1.0); the rest are clamped to ``[0, max_range]`` and
    scaled by ``max_range``. Applied on step and on reset.

    Args:
        config: frame size, range and invalid-pixel policy; use the one of the CNN that will
            read the output (``make_perception_transform`` does).
        in_keys: depth entries to read; default ``["depth"]``.
        out_keys: where to write; default: over the ``in_keys``.

    Raises:
        ValueError: at spec time or on data, if a frame is not ``(..., H, W)``.
    """

    def __init__(
        self,
        config: PerceptionConfig = PerceptionConfig(),
        in_keys: list | None = None,
        out_keys: list | None = None,
    ):
        in_keys = ["depth"] if in_keys is None else in_keys
        super().__init__(in_keys=in_keys, out_keys=in_keys if out_keys is None else out_keys)
        self.config = config

    def _apply_transform(self, depth: torch.Tensor) -> torch.Tensor:
        _check_trailing_shape("DepthPreprocess", self.in_keys, depth.shape, self.config.frame_shape, " metres")
        return preprocess_depth(depth, self.config)

    @apply_to_composite
    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        shape = observation_spec.shape
        _check_trailing_shape("DepthPreprocess", self.in_keys, shape, self.config.frame_shape, " metres")
        return Bounded(
            low=0.0,
            high=1.0,
            shape=(*shape[:-2], 1, *shape[-2:]),
            dtype=torch.float32,
            device=observation_spec.device,
        )


#: Frames the CNN maps at once on a CPU: 8 at a time took 0.4x the time per frame of 64 at once
#: (1 thread, 2-core x86_64 VM).
CPU_CHUNK = 8


class PerceptionTransform(Transform):
    """Frozen perception CNN: preprocessed depth ``(..., 1, 120, 160)`` -> ``(..., 64, 15, 20)``.

    The network is in eval mode, its parameters do not require grad and it runs under
    ``torch.no_grad()``, so a DQN optimiser can never change it and no graph is kept. It is a
    submodule of the transform: ``env.to(device)`` / ``transform.to(device)`` moves it. The maps
    are returned on the input's device. Applied on step and on reset; works for any batch shape.
    Expects the output of :class:`DepthPreprocess` (see :func:`make_perception_transform`).

    Args:
        model_or_checkpoint: a :class:`~torchrl_explore.perception.PerceptionNet` or the path
            of a checkpoint saved by ``save_checkpoint``.
        in_keys: preprocessed depth entries; default ``["depth"]``.
        out_keys: feature entries to write, one per in key; default ``["features"]``.
        del_keys: drop the ``in_keys`` from the output and the spec (saves replay memory when
            nothing downstream needs the depth).

    Raises:
        TypeError: if ``model_or_checkpoint`` is neither a network nor a path.
        ValueError: if in_keys and out_keys differ in length, or an input is not
            ``(..., 1, H, W)``.
    """

    def __init__(
        self,
        model_or_checkpoint: PerceptionNet | str | os.PathLike,
        in_keys: list | None = None,
        out_keys: list | None = None,
        del_keys: bool = False,
    ):
        model = _as_model(model_or_checkpoint)
        in_keys = ["depth"] if in_keys is None else in_keys
        out_keys = ["features"] if out_keys is None else out_keys
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        if len(self.in_keys) != len(self.out_keys):
            raise ValueError(f"PerceptionTransform: in_keys {self.in_keys} and out_keys {self.out_keys} differ in length")
        self.model = model.eval().requires_grad_(False)
        self.del_keys = del_keys

    def train(self, mode: bool = True) -> PerceptionTransform:
        """Keeps the CNN in eval mode whatever ``mode`` the env or policy asks for: it is frozen."""
        super().train(mode)
        self.model.eval()
        return self

    @property
    def _input_shape(self) -> tuple[int, int, int]:
        return (1, *self.model.config.frame_shape)

    def _apply_transform(self, x: torch.Tensor) -> torch.Tensor:
        _check_trailing_shape("PerceptionTransform", self.in_keys, x.shape, self._input_shape,
                              " (DepthPreprocess output)")
        lead = x.shape[:-3]
        device = next(self.model.parameters()).device
        frames = x.reshape(-1, *self._input_shape).to(device)
        # On a CPU the CNN runs fastest a few frames at a time: a large batch's activations
        # (2.4 MB a frame after the first conv) leave the cache (README, Speed).
        chunk = max(len(frames), 1) if device.type == "cuda" else CPU_CHUNK
        with torch.no_grad():  # (an empty batch splits into one empty part)
            maps = torch.cat([self.model.features(part) for part in frames.split(chunk)])
        return maps.reshape(*lead, *self.model.config.feature_shape).to(x.device)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._drop_inputs(super()._call(next_tensordict))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Applied as a module (a replay-buffer transform, the worker layout's collector): the
        same output as inside an env, ``del_keys`` included."""
        return self._drop_inputs(super().forward(tensordict))

    def _drop_inputs(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.del_keys:
            tensordict.exclude(*self.in_keys, inplace=True)
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        """Maps the reset frames; on a partial reset of a batched env (``"_reset"`` marks the
        sub-envs that restart) only those. TorchRL keeps the other sub-envs' maps from the input
        (their rows of the output are zeros), so the CNN never maps a frame twice."""
        rows = None if tensordict is None else tensordict.get("_reset", None)
        with set_missing_tolerance(self, True):
            if rows is None or tensordict_reset.batch_dims == 0 or rows.numel() != tensordict_reset.numel():
                return self._call(tensordict_reset)
            rows = rows.reshape(tensordict_reset.batch_size)
            if bool(rows.all()):
                return self._call(tensordict_reset)
            mapped = self._call(tensordict_reset[rows])
            for key in self.out_keys:
                value = mapped.get(key)
                full = value.new_zeros((*tensordict_reset.batch_size, *value.shape[rows.dim():]))
                full[rows] = value
                tensordict_reset.set(key, full)
            return self._drop_inputs(tensordict_reset)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if not isinstance(observation_spec, Composite):
            raise ValueError(f"PerceptionTransform needs a Composite observation spec, got {type(observation_spec).__name__}")
        observation_spec = observation_spec.clone()
        keys = observation_spec.keys(True, True)
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            if in_key not in keys:
                continue
            spec = observation_spec[in_key]
            _check_trailing_shape("PerceptionTransform", in_key, spec.shape, self._input_shape,
                                  " (DepthPreprocess output)")
            observation_spec[out_key] = Unbounded(
                shape=(*spec.shape[:-3], *self.model.config.feature_shape),
                dtype=torch.float32,
                device=spec.device,
            )
            if self.del_keys:
                del observation_spec[in_key]
        return observation_spec


def _as_model(model_or_checkpoint) -> PerceptionNet:
    if isinstance(model_or_checkpoint, PerceptionNet):
        return model_or_checkpoint
    if isinstance(model_or_checkpoint, (str, os.PathLike)):
        return load_checkpoint(model_or_checkpoint)
    raise TypeError(
        f"expected a PerceptionNet or a checkpoint path, got {type(model_or_checkpoint).__name__}"
    )


def make_perception_transform(
    model_or_checkpoint: PerceptionNet | str | os.PathLike | None = None,
    in_key="depth",
    out_key="features",
    del_keys: bool = False,
) -> Compose:
    """``DepthPreprocess -> PerceptionTransform`` with the preprocessing the CNN was trained with.

    Args:
        model_or_checkpoint: a network, a checkpoint path, or ``None`` for the shipped weights
            (``torchrl_explore/data/perception.pt``, installed with the package).
        in_key: the env's metric depth entry, ``(..., 120, 160)``; it is replaced by its
            preprocessed ``(..., 1, 120, 160)`` form.
        out_key: where the ``(..., 64, 15, 20)`` feature maps go.
        del_keys: drop the depth entry once the features are computed.

    Raises:
        FileNotFoundError: with no argument, if the shipped weights are not installed.
        CheckpointError: if the checkpoint is not a usable perception checkpoint.

    Examples:
        >>> env = TransformedEnv(GymEnv("torchrl_explore/StraightCorridor-v0"),
        ...                      make_perception_transform("perception.pt"))
        >>> env.rollout(3)["next", "features"].shape
        torch.Size([3, 64, 15, 20])
    """
    model = _as_model(shipped_checkpoint() if model_or_checkpoint is None else model_or_checkpoint)
    return Compose(
        DepthPreprocess(model.config, in_keys=[in_key]),
        PerceptionTransform(model, in_keys=[in_key], out_keys=[out_key], del_keys=del_keys),
    )


HISTORY_POOL = 5
"""Earlier frames are remembered as their feature maps averaged over 5 x 5 cells, 64 x 3 x 4 (768
numbers, against 19,200): where the walls were, not their detail, is what a turn needs later."""


def pool_features(features: torch.Tensor, kernel: int | tuple[int, int] = HISTORY_POOL) -> torch.Tensor:
    """Feature maps ``(..., C, H, W)`` -> their averages over ``kernel`` cells (rows x columns, or
    one size for both) ``(..., C, H/kh, W/kw)``.

    The cells must tile the maps exactly (15 x 20 by 5, or by 3 x 2), so the average of a
    mirrored map is the mirrored average: a mirror-symmetric control network can flip the pooled
    maps as it flips the full ones.
    """
    kh, kw = (kernel, kernel) if isinstance(kernel, int) else kernel
    *lead, c, h, w = features.shape
    if h % kh or w % kw:
        raise ValueError(f"pool_features: {h} x {w} maps do not split into {kh} x {kw} cells")
    pooled = nn.functional.avg_pool2d(features.reshape(-1, c, h, w), (kh, kw))
    return pooled.reshape(*lead, c, h // kh, w // kw)


class PoolFeatures(_AlsoOnReset):
    """Feature maps ``(..., C, H, W)`` -> :func:`pool_features` ``(..., C, H/k, W/k)``, on step and reset.

    Args:
        kernel: cell size.
        in_keys: feature entries; default ``["features"]``.
        out_keys: where to write; default ``["pooled"]``.
    """

    def __init__(self, kernel: int = HISTORY_POOL, in_keys: list | None = None, out_keys: list | None = None):
        super().__init__(in_keys=["features"] if in_keys is None else in_keys,
                         out_keys=["pooled"] if out_keys is None else out_keys)
        self.kernel = kernel

    def _apply_transform(self, features: torch.Tensor) -> torch.Tensor:
        return pool_features(features, self.kernel)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        observation_spec = observation_spec.clone()
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            if in_key in observation_spec.keys(True, True):
                spec = observation_spec[in_key]
                shape = pool_features(torch.zeros(spec.shape[-3:]), self.kernel).shape
                observation_spec[out_key] = Unbounded(shape=(*spec.shape[:-3], *shape), dtype=spec.dtype,
                                                      device=spec.device)
        return observation_spec


class SelectFrames(_AlsoOnReset):
    """Keeps some frames of a stack ``(..., N, C, H, W)`` (TorchRL's ``CatFrames`` output), on step and reset.

    Args:
        indices: the frames to keep, in that order (0 = the oldest of the stack).
        in_keys: stacked entries; written in place unless ``out_keys`` says otherwise.
    """

    def __init__(self, indices, in_keys: list, out_keys: list | None = None):
        super().__init__(in_keys=in_keys, out_keys=in_keys if out_keys is None else out_keys)
        self.indices = list(indices)

    def _apply_transform(self, stack: torch.Tensor) -> torch.Tensor:
        return stack[..., self.indices, :, :, :]

    @apply_to_composite
    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        shape = list(observation_spec.shape)
        shape[-4] = len(self.indices)
        return Unbounded(shape=shape, dtype=observation_spec.dtype, device=observation_spec.device)


def check_history_steps(steps) -> tuple[int, ...]:
    """``steps`` as a tuple of whole numbers >= 1 in increasing order, or a ValueError naming them."""
    if isinstance(steps, (str, bytes)) or not hasattr(steps, "__iter__"):
        raise ValueError(f"history steps must be a list of steps back, e.g. [8, 16, 24], got {steps!r}")
    steps = tuple(steps)
    if any(not is_whole(s) or s < 1 for s in steps) or list(steps) != sorted(set(steps)):
        raise ValueError(f"history steps must be whole numbers >= 1 in increasing order, got {list(steps)}")
    return steps


def check_pool_kernel(kernel, map_shape: tuple[int, int]) -> tuple[int, ...]:
    """``kernel`` as ``()`` (no pooling) or ``(rows, columns)`` whole numbers that tile ``map_shape``
    exactly, or a ValueError naming it."""
    if isinstance(kernel, (str, bytes)) or not hasattr(kernel, "__iter__"):
        raise ValueError(f"a pooling kernel must be [] or [rows, columns], e.g. [3, 2], got {kernel!r}")
    kernel = tuple(kernel)
    if kernel and (len(kernel) != 2 or any(not is_whole(k) or k < 1 for k in kernel)
                   or any(size % k for size, k in zip(map_shape, kernel))):
        raise ValueError(f"a pooling kernel must be [] or two whole numbers [rows, columns] that split the "
                         f"{map_shape[0]} x {map_shape[1]} feature maps exactly, e.g. [3, 2], got {list(kernel)}")
    return kernel


def history_frames(steps: tuple[int, ...]) -> tuple[int, list[int]]:
    """How many frames a memory of ``steps`` (increasing) keeps, and where in that stack (oldest
    first, the current frame last) the frames ``steps`` back lie."""
    span = steps[-1] + 1
    return span, [span - 1 - s for s in steps]


def make_history_transform(steps, in_key="features", out_key="history") -> Compose:
    """The features of frames ``steps`` steps back, pooled (:func:`pool_features`): ``(..., len(steps),
    64, 3, 4)`` under ``out_key``, the frame ``steps[0]`` back first.

    TorchRL's ``CatFrames`` keeps the last ``max(steps) + 1`` pooled frames of every sub-env (filled
    with the first frame at an episode's start, as if the robot had stood there) and
    :class:`SelectFrames` keeps the ones asked for. It needs the env's steps in order, so it goes
    on the env, after the perception transform.

    Raises:
        ValueError: ``steps`` is empty or not increasing whole numbers >= 1.
    """
    steps = check_history_steps(steps)
    if not steps:
        raise ValueError("make_history_transform needs at least one step back")
    span, picked = history_frames(steps)
    return Compose(
        PoolFeatures(in_keys=[in_key], out_keys=[out_key]),
        UnsqueezeTransform(-4, in_keys=[out_key]),
        CatFrames(span, dim=-4, in_keys=[out_key]),
        SelectFrames(picked, in_keys=[out_key]),
    )
