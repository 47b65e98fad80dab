"""The control network and its DQN pipeline: the building blocks a recipe composes.

    run = open_run(...)                               # options -> run folder (new or resumed)
    env = TrainEnv(...)                               # simulator + frozen perception transform
    actor = actor_for(config); policy, greedy = make_exploration_policy(actor, config)
    buffer = make_buffer(config)                      # TorchRL replay buffer (uniform)
    loss_module, target_updater = make_loss(actor, config)   # DQNLoss, Algorithm 1's target
    optimizer, scheduler = make_optimizer(loss_module, config)
    learner = Learner(loss_module, optimizer, scheduler, target_updater, buffer, config)
    checkpointer = Checkpointer(out, parts=..., buffer=buffer, episodes=RunningEpisodes(env, learner.n_step))
    collector = make_collector(env, policy, scale, ...)      # TorchRL collector
    checkpointer.attach(collector)                           # a resumed run's episodes go on where they were
    train_loop(run, collector=collector, buffer=buffer, learner=learner, checkpointer=checkpointer, ...)

``recipes/*.py`` show the whole composition.
"""

from .checkpointer import CheckpointError, Checkpointer
from .collection import Scale, WorkerError, make_collector, simulator_seed
from .config import PRESETS, DQNConfig, preset
from .episodes import RunningEpisodes
from .evaluator import Evaluator
from .learner import Learner
from .loss import algorithm1_loss, algorithm1_targets, make_loss
from .network import actor_for, make_actor, make_exploration_policy
from .optimizer import make_optimizer
from .recipe import Run, errors_as_exit, finish, open_run
from .replay import make_buffer
from .state import TrainState
from .train_env import TrainEnv, perception_net
from .trainer import TrainResult, train_loop

__all__ = [
    "PRESETS", "CheckpointError", "Checkpointer", "DQNConfig", "Evaluator", "Learner", "Run", "RunningEpisodes", "Scale", "TrainEnv",
    "TrainResult", "TrainState", "WorkerError", "actor_for", "algorithm1_loss", "algorithm1_targets", "errors_as_exit", "finish",
    "make_actor", "make_buffer", "make_collector", "make_exploration_policy", "make_loss", "make_optimizer",
    "open_run", "perception_net", "preset", "simulator_seed", "train_loop",
]
