"""Smoke tests of the dataset CLI commands (teleop, dataset info, dataset import) and bench_record.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from test_datasets import robot_bag_events, write_robot_bag, write_rosbag2_folder

from torchrl_explore.cli import main
from torchrl_explore.datasets import read_recording

ROOT = Path(__file__).resolve().parents[1]


def test_teleop_then_dataset_info_and_strip(tmp_path, capsys):
    out = tmp_path / "cli.mcap"
    assert main(["teleop", "--world", "circular_corridor", "complex_world", "--steps", "30", "--out", str(out),
                 "--start", "route", "--episode-steps", "10", "--label-noise", "0.1", "--seed", "3"]) == 0
    rec = read_recording(out)
    assert len(rec.labels) == 30 and rec.episodes.max() == 3  # 10-step episodes, 15 steps per world
    assert rec.metadata["env"]["start"] == "route" and rec.metadata["labeller"]["label_noise"] == 0.1
    summary, strip = tmp_path / "info.json", tmp_path / "strip.png"
    assert main(["dataset", "info", str(out), "--json", str(summary), "--strip", str(strip)]) == 0
    info = json.loads(summary.read_text())
    assert info["total"]["frames"] == 30 and info["files"][0]["worlds"] == ["circular_corridor", "complex_world"]
    assert strip.stat().st_size > 1000
    assert "total: 1 file(s), 30 frames" in capsys.readouterr().out


def test_dataset_import_with_topic_options_and_a_bad_file(tmp_path, capsys):
    bag, out = tmp_path / "robot.mcap", tmp_path / "imported.mcap"
    write_robot_bag(bag)
    assert main(["dataset", "import", str(bag), "--out", str(out), "--dead-band", "0.03", "--max-age", "1.0"]) == 0
    meta = read_recording(out).metadata["import"]
    assert meta["dead_band"] == 0.03 and meta["max_age"] == 1.0
    assert main(["dataset", "import", str(bag), "--out", str(out), "--depth-topic", "/nope"]) == 2
    assert "no /nope topic" in capsys.readouterr().err
    folder = tmp_path / "robot_bag"
    write_rosbag2_folder(folder, robot_bag_events(), storage_files=2)
    assert main(["dataset", "import", str(folder), "--out", str(out)]) == 0
    assert read_recording(out).metadata["source"]["bag"] == str(folder)
    assert main(["dataset", "import", str(tmp_path / "nothere"), "--out", str(out)]) == 2
    assert "nothere: no such file" in capsys.readouterr().err
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"x" * 100)
    assert main(["dataset", "info", str(garbage)]) == 2
    assert "garbage.mcap: not an MCAP file" in capsys.readouterr().err


def test_bench_record_prints_its_json():
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_record.py"), "--steps", "20",
                           "--repeats", "1"], capture_output=True, text=True, check=True, timeout=120)
    result = json.loads(done.stdout[done.stdout.index("{"):])
    assert result["steps"] == 20 and result["step_ms"] > 0 and result["step_ms_recording"] > 0
    assert {"overhead", "within_target", "bytes_per_frame", "machine"} <= set(result)
