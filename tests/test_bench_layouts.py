"""`bench_layouts` in miniature: generated layouts, their data, both encoders' ground-truth figures,
PPO with every default arm (the three rewards plain and clipped, online, demos + play), the report and its landscapes;
a second run reuses everything."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT


def _bench(tmp_path, *args):
    env = {**os.environ, "TDRP_BENCH_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "bench.bench_layouts", "--smoke", "--results", str(tmp_path / "LAYOUTS.md"), *args]
    return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _layout_rows(text: str, section: str) -> list[list[str]]:
    """The cells of the rows naming a layout in the tables of one `## section` of the report."""
    (body,) = [part for part in text.split("\n## ") if part.startswith(section)]
    return [[c.strip() for c in line.strip("|").split("|")] for line in body.splitlines() if line.startswith("| 900")]


# slow: the suite must stay well inside CI's 20 minutes on 2 cores (make test-slow runs it)
@pytest.mark.slow
def test_smoke_run_reports_every_layout_and_arm(tmp_path):
    proc = _bench(tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = (tmp_path / "LAYOUTS.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| 900")]
    assert [row[0] for row in _layout_rows(text, "Distance")] == ["9001", "9002"]
    summary, runs = _layout_rows(text, "Shaping")[:2], _layout_rows(text, "Shaping")[2:]
    # the eight default arms' last-100-episode success on each layout, then each run's four figures
    assert [row[0] for row in summary] == ["9001", "9002"] and all(len(row) == 9 for row in summary), summary
    assert all(cell.endswith("%") for row in summary for cell in row[1:]), summary
    assert len(runs) == 16 and all(cell.endswith("%") for row in runs for cell in row[3:]), runs
    assert "qrl + play: start climb" in text and "solved, >= 50%" in text
    assert "## Against the targets" in text and "## Does a distance figure predict the outcome?" in text
    assert all(
        (tmp_path / "results" / f"layouts-{png}.png").read_bytes()[:4] == b"\x89PNG" for png in ("grid", "success")
    )
    again = _bench(tmp_path, "--parts", "report")
    assert again.returncode == 0 and "layout 9001" not in again.stdout  # nothing trained again
    # a store from before the sampled evaluation: its rows are made again from the runs, not retrained
    (store,) = (tmp_path / "results").glob("layouts-rows-*.json")
    original = store.read_text()
    old = json.loads(original)
    for row in old["shaping"]:
        del row["sampled"]
    store.write_text(json.dumps(old))
    (policy,) = (tmp_path / "cache").glob("layouts/runs/layout9001-raw-clip-seed0-*/policy.zip")
    trained_at = policy.stat().st_mtime_ns
    proc = _bench(tmp_path, "--parts", "shaping", "--arms", "raw-clip", "--layouts", "9001")
    assert proc.returncode == 0, proc.stderr[-3000:]
    remade = json.loads(store.read_text())["shaping"]
    assert len(remade) == len(old["shaping"])
    assert [("sampled" in r) for r in remade] == [r["arm"] == "raw-clip" and r["layout"] == 9001 for r in remade]
    assert policy.stat().st_mtime_ns == trained_at
    assert [r for r in remade if "sampled" in r] == [
        r for r in json.loads(original)["shaping"] if r["arm"] == "raw-clip" and r["layout"] == 9001
    ]
    store.write_text(original)
    # the figures live beside the report, not in the cache: a fresh machine's report has every row
    shutil.rmtree(tmp_path / "cache")
    fresh = _bench(tmp_path, "--parts", "report")
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert [line for line in (tmp_path / "LAYOUTS.md").read_text().splitlines() if line.startswith("| 900")] == rows
    # a guarded arm (`shape --support`): its reward model carries the demos' states, and its row joins the store
    proc = _bench(tmp_path, "--parts", "shaping", "--arms", "qrl-support-clip", "--layouts", "9001")
    assert proc.returncode == 0, proc.stderr[-3000:]
    (config,) = (tmp_path / "cache").glob("layouts/runs/layout9001-qrl-support-clip-seed0-*/config.json")
    assert json.loads(config.read_text())["reward"]["support"]["states"] > 0
    assert ("qrl-support-clip", 9001) in {(r["arm"], r["layout"]) for r in json.loads(store.read_text())["shaping"]}
    # a store without distance rows (the distance part not run yet): every layout with runs is still
    # reported, its distance figures not measured; a store with nothing in it rewrites no report
    kept = json.loads(store.read_text())
    store.write_text(json.dumps(kept | {"distance": []}))
    proc = _bench(tmp_path, "--parts", "report")
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = (tmp_path / "LAYOUTS.md").read_text()
    table = _layout_rows(report, "Distance")
    assert [row[0] for row in table] == ["9001", "9002"] and all("not measured" in row for row in table), table
    assert [row[0] for row in _layout_rows(report, "Shaping")[:2]] == ["9001", "9002"]
    store.write_text(json.dumps({"distance": [], "shaping": []}))
    proc = _bench(tmp_path, "--parts", "report")
    assert proc.returncode != 0 and "nothing to report" in proc.stderr
    assert (tmp_path / "LAYOUTS.md").read_text() == report
