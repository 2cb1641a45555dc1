"""examples/robot_loop.py: a fake robot at a fixed control rate against a real server on loopback."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from test_serve import served, small

ROOT = Path(__file__).resolve().parents[1]
LOOP = ROOT / "examples" / "robot_loop.py"


def test_the_example_robot_loop_drives_a_served_policy_and_reports_its_latency(tmp_path: Path) -> None:
    policy = small("udit")  # horizon 16, 2 observation steps, 8 actions per chunk
    out = tmp_path / "loop.json"
    with served(policy) as server:
        done = subprocess.run([sys.executable, str(LOOP), "--server", server.url, "--steps", "24", "--prefetch", "3",
                               "--out", str(out)], capture_output=True, text=True, timeout=120)
        measured = subprocess.run([sys.executable, str(LOOP), "--server", server.url, "--steps", "4"],
                                  capture_output=True, text=True, timeout=120)
        refused = subprocess.run([sys.executable, str(LOOP), "--server", server.url, "--prefetch", "8"],
                                 capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == (f"robot loop: {server.url}, DiffusionPolicy, 7-D actions (meaning unknown), observations "
                        "object, robot0_eef_pos; 20 Hz (the default; the policy does not record its rate), prefetch 3")
    assert lines[1].startswith("24 steps at 20 Hz: ") and " missed deadlines, " in lines[1]
    for line, name in zip(lines[2:], ("act ms per step", "server ms/chunk"), strict=True):
        assert re.fullmatch(rf"{name} +p50 +[0-9.]+ +p90 +[0-9.]+ +p99 +[0-9.]+ +max +[0-9.]+", line), line
    result = json.loads(out.read_text())
    # Every step was acted on with an action of the policy's width, the first chunk's included.
    assert result["steps"] == 24 and result["actions"] == 25 and result["action_dim"] == 7
    assert result["prefetch"] == 3 and result["chunks"] >= 25 // 8
    assert result["act_ms"]["p50"] <= result["act_ms"]["max"] and result["server_ms"]["max"] > 0
    # By default k is measured from three chunks before the loop starts, within what the chunk allows.
    assert measured.returncode == 0, measured.stderr
    header = next(line for line in measured.stdout.splitlines() if line.startswith(f"robot loop: {server.url}"))
    assert 1 <= int(re.fullmatch(r".*, prefetch (\d+)", header).group(1)) <= 7
    assert refused.returncode == 2 and refused.stderr.startswith("robot_loop: error: prefetch 8: the served policy "
                                                                  "allows at most 7 ")
