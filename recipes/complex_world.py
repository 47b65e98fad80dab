"""World with obstacles: a ring corridor with boxes and cylinders in the way (Tai & Liu 2016, Sec. 5.3).

The paper's training never converged in its world with obstacles. The default here is the
``tuned`` preset (target network, double DQN, Huber loss, Adam, random starts along the route);
``--preset paper`` runs Table 1 for comparison.

    python recipes/complex_world.py                          # tuned preset
    python recipes/complex_world.py --preset paper --iterations 15000

The run folder holds config.json, metrics/ (CSV), checkpoints/, policy.pt and the PNG plots.
The composition (env + frozen perception transform -> collector -> replay buffer -> DQNLoss)
is ``torchrl_explore.control.trainer.train``, shared by the three recipes.
"""

import sys

from torchrl_explore.control.recipe import main

if __name__ == "__main__":
    main(world="complex_world", default_preset="tuned", description=__doc__, argv=sys.argv[1:])
