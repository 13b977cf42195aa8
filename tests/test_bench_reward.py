"""bench_reward, run small: every shape, batch and model measured, each ratio printed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_shape_and_batch_is_measured_beside_the_unguarded():
    command = [sys.executable, "-m", "bench.bench_reward", "--rounds", "1", "--states", "300"]
    proc = subprocess.run(
        command, cwd=ROOT, capture_output=True, text=True, timeout=300, env=os.environ | {"OMP_NUM_THREADS": "1"}
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line.split() for line in proc.stdout.splitlines() if line.rstrip().endswith("x")]
    # three observation shapes: two batches each for the distance, then the search; two models each
    # for SAC's sampled batch
    assert len(rows) == 18, proc.stdout
    assert all(float(row[-1].rstrip("x")) > 0 for row in rows)
