"""Circular corridor: keep going round a closed ring corridor (Tai & Liu 2016, Sec. 5.2).

The paper's best robot managed one lap, about 130 steps (score 80), and then crashed; one lap
of ``circular_corridor`` is about 131 steps here. ``--preset paper`` is its Table 1;
``--preset tuned`` is our best settings.

    python recipes/circular_corridor.py                      # paper preset, 15,000 iterations
    python recipes/circular_corridor.py --preset tuned --seed 1
    python recipes/circular_corridor.py --world my_ring.json --out runs/my_ring

The run folder holds config.json, metrics/ (CSV), checkpoints/, policy.pt and the PNG plots.
The composition (env + frozen perception transform -> collector -> replay buffer -> DQNLoss)
is ``torchrl_explore.control.trainer.train``, shared by the three recipes.
"""

import sys

from torchrl_explore.control.recipe import main

if __name__ == "__main__":
    main(world="circular_corridor", default_preset="paper", description=__doc__, argv=sys.argv[1:])
