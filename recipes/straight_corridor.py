"""Straight corridor: learn to drive to the dead end (Tai & Liu 2016, Sec. 5.1).

The paper's robot reached the end wall, about 30 steps, score about -20 (30 moves, then -50 at
the wall). ``--preset paper`` is its Table 1; ``--preset tuned`` is our best settings.

    python recipes/straight_corridor.py                      # paper preset, 15,000 iterations
    python recipes/straight_corridor.py --iterations 300 --out runs/try
    python recipes/straight_corridor.py --resume runs/try --iterations 600

The run folder holds config.json, metrics/ (CSV), checkpoints/, policy.pt and the PNG plots.
The composition (env + frozen perception transform -> collector -> replay buffer -> DQNLoss)
is ``torchrl_explore.control.trainer.train``, shared by the three recipes.
"""

import sys

from torchrl_explore.control.recipe import main

if __name__ == "__main__":
    main(world="straight_corridor", default_preset="paper", description=__doc__, argv=sys.argv[1:])
