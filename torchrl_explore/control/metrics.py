"""The run's metrics: TorchRL's logger (CSV, what ``plot`` reads, or TensorBoard), written in
blocks.

The loop logs a few scalars every iteration; TorchRL's CSV logger opens, writes and flushes a
file per scalar. :class:`MetricLog` keeps them and hands them to the logger at each checkpoint
(:meth:`MetricLog.flush`), which is also the point a resumed run continues from: rows logged
after the last checkpoint are dropped on resume either way.
"""

from __future__ import annotations

from pathlib import Path

from torchrl.record.loggers import get_logger


def make_logger(kind: str, out: Path):
    """TorchRL's CSV logger, or TensorBoard when it is installed (a clear error when not)."""
    try:
        return get_logger(kind, logger_name=str(out), experiment_name="metrics")
    except ImportError as e:
        raise ValueError(f"logger {kind!r} is not available ({e}); install it with "
                         f"pip install 'torchrl_explore[tensorboard]', or use the default csv logger") from e


class MetricLog:
    """Scalars namespaced ``train/``, ``eval/``, ``time/``, kept until :meth:`flush`.

    Args:
        logger: a TorchRL logger.
    """

    def __init__(self, logger):
        self.logger = logger
        self._rows: list[tuple[str, float, int]] = []

    def __call__(self, name: str, value: float, step: int) -> None:
        self._rows.append((name, float(value), step))

    def flush(self) -> None:
        """Hand every kept scalar to the logger, in the order logged."""
        for name, value, step in self._rows:
            self.logger.log_scalar(name, value, step=step)
        self._rows.clear()


__all__ = ["MetricLog", "make_logger"]
