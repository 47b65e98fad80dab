"""World with obstacles: a ring corridor with boxes and cylinders in the way (Tai & Liu 2016, Sec. 5.3).

The paper's training never converged in its world with obstacles. The default here is the
``tuned`` preset (target network, double DQN, Huber loss, Adam, random starts along the route);
``--preset paper`` runs Table 1 for comparison.

    python recipes/complex_world.py                          # tuned preset
    python recipes/complex_world.py --preset paper --iterations 15000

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
    """Train on the complex world; ``argv`` as on the command line (``None``: ``sys.argv``)."""
    run = open_run(argv, world="complex_world", default_preset="tuned", description=__doc__)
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
