"""The training env: the world's simulator as a TorchRL env, the frozen perception CNN on top.

    simulator (GymEnv of CorridorEnv: ``depth`` 120x160 m)
        -> DepthPreprocess -> PerceptionTransform (frozen CNN: ``features`` 64x15x20)
        [-> LastAction (``last_action``: the command taken last), for ``DQNConfig.last_action``]
        [-> history (earlier frames' pooled features: CatFrames), for ``DQNConfig.history``]

With end-to-end fine-tuning the CNN belongs to the actor, and the transform only preprocesses.
"""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.envs import Compose, EnvBase, LastAction, TransformedEnv

from ..batched import BatchedCorridorEnv
from ..commands import REST
from ..envs import CorridorEnv, make_gym_env
from ..perception.checkpoint import load_checkpoint, shipped_checkpoint
from ..perception.model import PerceptionNet
from ..teleop.expert import ExpertConfig
from ..transforms import DepthPreprocess, make_history_transform, make_perception_transform
from .network import HISTORY, LAST_ACTION


@dataclass(frozen=True)
class TrainEnv:
    """A picklable factory of the training env (a Ray collector builds it remotely). Its two
    parts are what the worker layout needs apart: the simulators run in worker processes, the
    transform in the learner's.

    Args:
        world: what :class:`~torchrl_explore.envs.CorridorEnv` takes (a world, "random", a list).
        perception: perception checkpoint; ``None`` = the shipped weights.
        overrides: :class:`~torchrl_explore.envs.EnvConfig` fields (the DQN config's ``env``).
        device: device of the env's tensors (and of the batched backend's simulation).
        finetune: the CNN is the actor's (end to end); the transform only preprocesses.
        backend: "pybullet" (one simulator) or "batched" (``envs`` robots in one
            :class:`~torchrl_explore.batched.BatchedCorridorEnv`).
        envs: robots of the batched backend.
        seed: seeds the batched backend's pool of random worlds (the run's seed).
        random_pool: random worlds in that pool.
        hard_worlds: share of the pool's episodes started in a world whose last episode crashed
            (:class:`~torchrl_explore.batched.BatchedCorridorEnv`'s ``hard_worlds``).
        expert: the batched backend labels every frame with the command of an expert of this
            rule (the config's :meth:`~.config.DQNConfig.expert_labels`, for its ``expert_margin``
            loss); ``None``: no labels.
        last_action: the transform also writes the command taken last (TorchRL's
            ``LastAction``; :data:`~torchrl_explore.commands.REST` after a reset) for the
            config's ``last_action`` network. It needs the env's step, so it runs where the env
            does: not in the worker layout, which applies the transform to collected data.
        history: the transform also writes the pooled features of the frames this many steps
            back (:func:`~torchrl_explore.transforms.make_history_transform`) for the config's
            ``history`` network; like ``last_action`` it runs where the env does.
    """

    world: object
    perception: str | None
    overrides: dict
    device: str = "cpu"
    finetune: bool = False
    backend: str = "pybullet"
    envs: int = 1
    seed: int = 0
    random_pool: int = 64
    hard_worlds: float = 0.0
    expert: ExpertConfig | None = None
    last_action: bool = False
    history: tuple[int, ...] = ()

    def simulator(self) -> EnvBase:
        if self.backend == "batched":
            return BatchedCorridorEnv(self.world, num_envs=self.envs, device=self.device, seed=self.seed,
                                      random_pool=self.random_pool, hard_worlds=self.hard_worlds, expert=self.expert,
                                      **self.overrides)
        return make_gym_env(self.world, device=self.device, **self.overrides)

    def transform(self):
        transform = actor_input_transform(self.perception, self.finetune, del_keys=True)
        if self.last_action:
            transform = Compose(transform, last_action_transform())
        if self.history:
            transform = Compose(transform, make_history_transform(self.history, out_key=HISTORY))
        return transform.to(self.device)

    def __call__(self) -> TransformedEnv:
        return TransformedEnv(self.simulator(), self.transform())


def actor_input_transform(perception, finetune: bool, del_keys: bool = False):
    """What turns a ``depth`` frame into the actor's input: the perception Compose, or (end to
    end) its :class:`DepthPreprocess` alone."""
    if finetune:
        return DepthPreprocess(perception_net(perception).config)
    return make_perception_transform(perception, del_keys=del_keys)


def last_action_transform() -> LastAction:
    """TorchRL's ``LastAction``: the command taken last under ``last_action``, at rest after a reset."""
    return LastAction(out_keys=[LAST_ACTION], default=REST)


def perception_net(perception) -> PerceptionNet:
    """The perception CNN of a checkpoint (``None``: the shipped weights)."""
    return load_checkpoint(perception if perception is not None else shipped_checkpoint())


def make_test_env(world, overrides: dict) -> CorridorEnv:
    """The plain gymnasium env of the test episodes: jittered starts, scored with the paper's
    reward whatever reward trains, so that every run's test scores compare."""
    return CorridorEnv(world, **{**overrides, "start": "jitter", "reward": "paper"})


__all__ = ["TrainEnv", "actor_input_transform", "make_test_env", "perception_net"]
