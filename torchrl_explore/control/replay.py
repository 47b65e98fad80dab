"""The replay buffer: TorchRL's ``TensorDictReplayBuffer``, uniform (the paper's) or prioritised,
and the n-step returns folded into transitions on their way in."""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs.transforms import MultiStepTransform

from ..compat import multistep_window, set_multistep_window
from .config import DQNConfig
from .prioritized import make_prioritized_sampler

DONE_KEYS = ("done", "terminated", "truncated")
_END = "_end"  # where a step's done flags ride through MultiStepTransform (see NStepReturns)


def make_buffer(config: DQNConfig, device="cpu") -> TensorDictReplayBuffer:
    """``buffer_size`` transitions on ``device``, sampled ``batch_size`` at a time; uniformly
    unless ``config.prioritized``."""
    sampler = make_prioritized_sampler(config.buffer_size) if config.prioritized else RandomSampler()
    return TensorDictReplayBuffer(storage=LazyTensorStorage(config.buffer_size, device=device),
                                  sampler=sampler, batch_size=config.batch_size)


class NStepReturns:
    """n-step transitions from one-step ones (``DQNConfig.n_steps``), with TorchRL's ``MultiStepTransform``.

    Each call takes one frame per robot, the robots in the same order every call, and returns the
    transitions of the frames of ``n_steps - 1`` calls ago: reward r_t + gamma r_(t+1) + ... up
    to n rewards or the episode's end, ``("next", ...)`` the state after the last of them, and
    ``steps_to_next_obs``, which TorchRL's TD(0) estimator raises gamma to.

    Written around the transform because it keeps the done flags of the window's first step
    (torchrl 0.15): a window that runs into a crash would bootstrap from the crash frame. So each
    step's flags also travel under a key the transform moves with the next state, and are put
    back from there. A checkpoint holds the window (:meth:`state_dict`), so a resumed run stores
    the transitions its last frames were waiting for.
    """

    def __init__(self, n_steps: int, gamma: float):
        self.transform = MultiStepTransform(n_steps, gamma)
        self.robots: int | None = None

    def __call__(self, frames: TensorDictBase) -> TensorDictBase | None:
        if self.robots is None:
            self.robots = frames.numel()
        if frames.numel() != self.robots:  # a run's last batch, cut to its iterations: the run ends with it
            return None
        frames = frames.clone()  # a copy: the collector writes its next batch into the same tensors
        flags = [key for key in DONE_KEYS if key in frames["next"].keys()]
        for key in flags:
            frames["next", _END + key] = frames["next", key]
        out = self.transform.inv(frames.reshape(-1, 1))
        if out is None:
            return None
        out = out.reshape(-1).exclude("gamma", "nonterminal", ("next", "original_reward"))
        for key in flags:
            out["next", key] = out["next"].pop(_END + key)
        return out

    def state_dict(self) -> dict:
        """The window: the transform's frames of the last ``n_steps`` calls, as plain tensors (weights-only)."""
        window = multistep_window(self.transform)
        return {"robots": self.robots, "window": None if window is None else window.to_dict(),
                "steps": 0 if window is None else window.shape[-1]}

    def load_state_dict(self, state: dict, device=None) -> None:
        """Put back the window of :meth:`state_dict`, on ``device`` (the frames' that follow)."""
        self.robots = state["robots"]
        if state["window"] is not None:
            set_multistep_window(self.transform, TensorDict(state["window"], batch_size=[self.robots, state["steps"]],
                                                            device=device))


__all__ = ["NStepReturns", "make_buffer"]
