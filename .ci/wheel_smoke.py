"""The package as a user installs it: run from outside the checkout by the venv the wheel went into.

Checks that the import comes from that venv (not the checkout), that the shipped perception weights
load with no argument and compute features on a TorchRL env, and that a shipped policy runs by name
from the console script. Usage: ``VENV/bin/python wheel_smoke.py CHECKOUT`` (from another folder).
"""

import subprocess
import sys
from pathlib import Path

import torch

torch.set_num_threads(1)

checkout = Path(sys.argv[1]).resolve()

import torchrl_explore  # noqa: E402
from torchrl.envs import GymEnv, TransformedEnv  # noqa: E402

from torchrl_explore.transforms import make_perception_transform  # noqa: E402

package = Path(torchrl_explore.__file__).resolve()
assert checkout not in package.parents and Path(sys.prefix).resolve() in package.parents, package

env = TransformedEnv(GymEnv("torchrl_explore/CircularCorridor-v0"), make_perception_transform())
features = env.reset()["features"]
env.close()
assert features.shape == (64, 15, 20), features.shape

cli = Path(sys.executable).with_name("torchrl-explore")
done = subprocess.run([str(cli), "evaluate", "--policy", "circular_corridor", "--episodes", "1", "--max-steps", "5",
                       "--start", "fixed"], capture_output=True, text=True, timeout=300)
assert done.returncode == 0 and "| circular_corridor | circular_corridor | 1 |" in done.stdout, done.stdout + done.stderr
print(f"wheel smoke: {package.parent} imported, shipped perception features {tuple(features.shape)}, "
      f"shipped policy circular_corridor evaluated by name: ok")
