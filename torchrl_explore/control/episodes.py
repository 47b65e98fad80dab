"""The running episodes of the in-process layouts, in a checkpoint: a resumed run goes on bit for bit.

With one simulator in the process (pybullet, or the batched backend's robots) a checkpoint holds
what the next frame depends on besides the networks and the replay buffer:

    simulator   the pybullet episode (physics, book-keeping, RNG) or every robot's, with the pool's
                crash flags and the env's generator (``get_state`` / ``restore_on_next_reset``)
    transform   the env transforms' state (``CatFrames``' frames behind the history)
    carrier     the collector's next input: the features, the last command and the history the
                policy acts on next
    window      the n-step returns' last frames, whose transitions wait for later rewards

With workers or Ray the simulators run elsewhere and a resumed run starts new episodes.
"""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from ..batched import BatchedCorridorEnv
from ..compat import collector_carrier, gym_env_of
from .replay import NStepReturns


class RunningEpisodes:
    """Save and restore the running episodes of ``env`` (the in-process training env).

    Args:
        env: the transformed training env the collector steps.
        window: the learner's n-step returns (``Learner.n_step``), or ``None``.

    Restoring is in two steps, around building the collector: :meth:`load_state_dict` before
    (the simulator resumes at the collector's first reset), :meth:`attach` after (the transforms
    and the collector's next input, which that reset set afresh).
    """

    def __init__(self, env: TransformedEnv, window: NStepReturns | None):
        self.env, self.window = env, window
        base = env.base_env
        batched = isinstance(base, BatchedCorridorEnv)
        self.backend = "batched" if batched else "pybullet"
        self.simulator = base if batched else gym_env_of(env)
        self.collector = None
        self._after_reset: dict | None = None

    def state_dict(self) -> dict:
        """Everything listed above, as plain tensors and types (a weights-only checkpoint)."""
        if self.collector is None:
            raise RuntimeError("RunningEpisodes.attach(collector) first: the collector holds the next input")
        simulator = self.simulator.get_state()
        if "physics" in simulator:  # pybullet's saveBullet file
            simulator["physics"] = torch.frombuffer(bytearray(simulator["physics"]), dtype=torch.uint8)
        return {"backend": self.backend, "simulator": simulator, "transform": self.env.transform.state_dict(),
                "carrier": collector_carrier(self.collector).to_dict(),
                "window": self.window.state_dict() if self.window is not None else None}

    def load_state_dict(self, state: dict) -> bool:
        """Resume ``state`` at the collector's first reset; returns whether it fits this env (the
        same backend, number of robots and kind of device: a run resumed with another ``--envs`` or
        ``--device`` starts new episodes)."""
        if state["backend"] != self.backend:
            warnings.warn(f"the checkpoint's running episodes are of the {state['backend']} backend; this run is on "
                          f"{self.backend}: its episodes start anew", stacklevel=2)
            return False
        simulator = dict(state["simulator"])
        if "physics" in simulator:
            simulator["physics"] = simulator["physics"].numpy().tobytes()
        try:
            self.simulator.restore_on_next_reset(simulator)
        except ValueError as e:  # saved for another number of robots, or on another kind of device
            warnings.warn(f"{e}: the robots start new episodes", stacklevel=2)
            return False
        if self.window is not None and state["window"] is not None:
            self.window.load_state_dict(state["window"], device=self.env.device)
        self._after_reset = state
        return True

    def attach(self, collector) -> None:
        """Save from ``collector`` from now on; after :meth:`load_state_dict`, put back what its
        first reset set afresh: the transforms' frames and its next input."""
        self.collector = collector
        if self._after_reset is not None:
            state, self._after_reset = self._after_reset, None
            if state["carrier"] is not None:  # None: a checkpoint from before the memory transforms
                self.env.transform.load_state_dict(state["transform"])
                carrier = collector_carrier(collector)
                carrier.update(TensorDict(state["carrier"], batch_size=carrier.batch_size, device=self.env.device))


__all__ = ["RunningEpisodes"]
