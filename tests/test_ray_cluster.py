"""Ray beyond one machine: collectors on the worker nodes of a multi-node cluster (Ray's own test
harness, several nodes on this machine), a node lost mid-run, and the resume (control/collection.py)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_explore.perception.checkpoint import save_checkpoint
from torchrl_explore.perception.model import PerceptionNet

ray = pytest.importorskip("ray", reason="ray is an optional extra: pip install 'torchrl_explore[ray]'")
from ray.cluster_utils import Cluster  # noqa: E402
from ray.util.state import list_actors  # noqa: E402

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "straight_corridor.py"
TINY = dict(hidden=[16, 8, 8], buffer_size=64, batch_size=8, learning_starts=8, q_every=10, test_every=1000,
            test_episodes=1, test_max_steps=5, checkpoint_every=10, eval_states=2, eps_steps=40)


@pytest.fixture
def cluster():
    """A head that runs no collector (0 CPUs: its cores are the learner's) and two 1-CPU worker nodes."""
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    workers = [cluster.add_node(num_cpus=1) for _ in range(2)]
    ray.init(address=cluster.address, log_to_driver=False)  # for the state API
    yield cluster, workers
    ray.shutdown()
    cluster.shutdown()


def _collector_nodes() -> dict[str, str]:
    """Actor id -> node id of the live collector actors."""
    return {a.actor_id: a.node_id for a in list_actors(filters=[("state", "=", "ALIVE")])
            if "Collector" in a.class_name}


@pytest.mark.slow
def test_a_node_lost_mid_run_stops_the_run_naming_it_and_the_run_resumes_on_a_new_node(tmp_path, cluster):
    cluster, workers = cluster
    torch.manual_seed(0)
    perception = save_checkpoint(tmp_path / "perception.pt", PerceptionNet())
    run, latest = tmp_path / "run", tmp_path / "run" / "checkpoints" / "latest"
    common = [*(f"--set={k}={json.dumps(v)}" for k, v in TINY.items()), "--workers", "2", "--ray", cluster.address,
              "--no-plots"]
    proc = subprocess.Popen([sys.executable, str(RECIPE), "--iterations", "5000", "--perception", str(perception),
                             "--out", str(run), *common], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not (latest.exists() and latest.read_text() >= "it_000020"):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-2000:]
            time.sleep(0.2)
        where = _collector_nodes()
        # one collector on each worker node, none on the head
        assert sorted(where.values()) == sorted(node.node_id for node in workers), where
        victim = workers[1]
        cluster.remove_node(victim)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, err[-2000:]
    message = err.strip().splitlines()[-1]
    assert f"node {victim.node_id}" in message and "its node died" in message, message
    stopped = re.search(r"stopped at iteration (\d+), its last checkpoint \((it_\d+)\) is intact", message)
    assert stopped and latest.read_text() == stopped[2], message  # nothing written after the failure
    assert "Traceback" not in err

    cluster.add_node(num_cpus=1)  # a replacement machine
    target = int(stopped[1]) + 30
    resumed = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run), "--iterations", str(target), *common],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"trained straight_corridor: {target} iterations" in resumed.stdout
    assert latest.read_text() == f"it_{target:06d}" and (run / "policy.pt").is_file()
