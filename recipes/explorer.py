"""The explorer: one policy for worlds it has never seen, trained on a pool of random worlds.

Each policy of the three paper worlds masters its own world and fails most others. This recipe
trains on a pool of ``--random-pool`` random worlds (rings both ways, non-convex loops, corners of
60-150 degrees, widths 1.4-2.6 m, dead-end side corridors, obstacles, walls 0.3-2 m high; see
``torchrl-explore worlds generate``) with the batched backend: ``--envs`` robots step at once in
torch, each starting a new episode in a world drawn from the pool. The pool is seeded by
``--seed`` and never holds a world of ``worlds generate --seed``, so those stay unseen. The
``explorer`` preset is ``tuned`` (progress reward, episodes end after 20 steps without route
progress) with what reached the most unseen worlds (README, The explorer): the expert-margin
loss (3.0) towards labels that take bends on their outer side, a fifth of the pool open routes
and a fifth with an obstacle just past a corner, a left-right symmetric network on the shipped
symmetric CNN's features (averaged over 3 x 2 cells), the last command, the pooled features of
the frames 8, 16 and 24 steps back, 3-step returns, 250,000 frames with a checkpoint every 25,000.

    python recipes/explorer.py                                   # 250k frames, 64 robots, 1000 worlds
    python recipes/explorer.py --device cuda --envs 256          # on a GPU
    torchrl-explore evaluate --policy runs/random-explorer-seed0/policy.pt --world random --episodes 5
    torchrl-explore evaluate --policy explorer --world circular_corridor   # the shipped seeds: explorer, explorer-s1, -s2
    python recipes/explorer.py --init-policy explorer --iterations 100000 --set eps_init=0.3   # fine-tune it

The run folder holds config.json, metrics/ (CSV), checkpoints/, policy.pt and the PNG plots.
"""

import numpy as np
import torch

from torchrl_explore.control import (
    Checkpointer, Evaluator, Learner, RunningEpisodes, TrainEnv, TrainState, errors_as_exit, finish, make_buffer,
    make_collector, make_exploration_policy, make_loss, make_optimizer, open_run, perception_net, simulator_seed,
    train_loop,
)


def main(argv=None, on_iteration=None):
    """Train the explorer; ``argv`` as on the command line (``None``: ``sys.argv``)."""
    run = open_run(argv, world="random", default_preset="explorer", description=__doc__,
                   backend="batched", envs=64, updates_per_batch=4, random_pool=1000)
    config, scale = run.config, run.scale
    torch.set_num_threads(run.threads)
    torch.manual_seed(run.seed)
    np.random.seed(run.seed)  # TorchRL's prioritised sampler draws from numpy's global RNG

    # Env: the simulator (pybullet, or --backend batched: --envs robots in torch), then the frozen
    # perception CNN as a TorchRL transform (features 64x15x20). With workers or Ray the collector
    # builds its own envs from the factory.
    make_env = TrainEnv(run.env_world, run.perception, config.env, run.device, config.finetune_perception,
                        scale.backend, scale.envs, run.seed, scale.random_pool, scale.hard_worlds,
                        expert=config.expert_labels(), last_action=config.last_action,
                        history=config.history)
    env = make_env() if scale.in_process else None
    if env is not None:
        env.set_seed(run.seed)

    # Model: the control Q-network on the features (or end to end on the depth), epsilon-greedy.
    cnn = perception_net(run.perception) if config.finetune_perception else None
    actor = run.actor(cnn)
    policy, greedy = make_exploration_policy(actor, config)

    # Replay buffer, DQN loss with Algorithm 1's target, optimiser and learning-rate schedule.
    buffer = make_buffer(config, run.device)
    loss_module, target_updater = make_loss(actor, config)
    optimizer, scheduler = make_optimizer(loss_module, config)
    learner = Learner(loss_module, optimizer, scheduler, target_updater, buffer, config)

    # The paper's evaluation: Q-values of a fixed state set, greedy test episodes, best weights.
    evaluator = Evaluator(run.out, actor, config, run.env_world, run.perception, run.name, run.seed)

    # Checkpoints hold every part above and, with the simulators in this process, their running
    # episodes; a resumed run restores them all before collecting.
    episodes = RunningEpisodes(env, learner.n_step) if env is not None else None
    checkpointer = Checkpointer(run.out, buffer=buffer, episodes=episodes, parts=dict(
        actor=actor, loss=loss_module, optimizer=optimizer, scheduler=scheduler, greedy=greedy, evaluation=evaluator))
    state = checkpointer.restore() if run.resumed else TrainState()
    state.start_episodes(scale.simulators, keep=checkpointer.episodes_restored)

    # Collector: one simulator here, N worker processes, or Ray collectors (--workers, --ray).
    collector = make_collector(make_env, policy, scale, env=env, seed=simulator_seed(run.seed, state.iteration),
                               device=run.device, init_random_frames=max(config.learning_starts - state.iteration, 0))
    checkpointer.attach(collector)  # after the collector, whose first reset and draws a resumed run undoes

    result = train_loop(run, collector=collector, buffer=buffer, learner=learner, greedy=greedy,
                        evaluator=evaluator, checkpointer=checkpointer, state=state, on_iteration=on_iteration)
    finish(run, result)
    return result


if __name__ == "__main__":
    with errors_as_exit(__file__):
        main()
