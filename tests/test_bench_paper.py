"""`make bench-paper` in miniature: every part runs on tiny real data and writes its report;
the chain's handoff works with two scripted skills."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from bench import bench_paper
from bench.lib.cache import CACHE_VARIABLE, cache_root, entry, run_key
from bench.lib.rewards import true_distance
from tdrp_cli.envs import make_env
from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.rl.presets import MAZE
from tdrp_cli.rl.train import TrainConfig
from tdrp_cli.rollout import episode_seed, rollout


def table_rows(text: str, heading: str) -> dict[str, list[str]]:
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = [line.strip("|").split("|") for line in section.splitlines() if line.startswith("| ")]
    return {cells[0].strip(): [c.strip() for c in cells[1:]] for cells in rows[1:]}


# slow: the suite must stay well inside CI's 20 minutes on 2 cores (make test-slow runs it)
@pytest.mark.slow
def test_smoke_run_writes_every_table_and_figure(tmp_path):
    results = tmp_path / "RESULTS.md"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.bench_paper", "--smoke", "--mazes", "medium",
         "--out", str(tmp_path / "out"), "--results", str(results)],
        cwd=ROOT, env={**os.environ, "TDRP_BENCH_CACHE": str(tmp_path / "cache")},
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = results.read_text()
    assert proc.stdout.strip() == text.strip()  # the report is the result, on stdout
    distance = table_rows(text, "## Distance quality, maze:medium")
    methods = ["tdrp step=25", "qrl", "vae", "contrastive", "identity", "mlr", "dreamer"]
    expected = methods + ["qrl play-ig"] + [f"tdrp step={s}" for s in (10, 30, 50, 80)]
    assert list(distance)[: len(expected)] == expected
    assert distance["identity"][:-1] == distance["raw obs"][:-1]  # identity is the raw observations
    assert distance["true distance"][3] == "1.000"  # descent on the true distance always arrives
    for cells in distance.values():
        assert all(c in ("-", "") or -1 <= float(c) <= 1 for c in cells[:-1])
    shaping = table_rows(text, "## PPO shaped by each reward model")
    assert list(shaping) == ["raw", *methods, "qrl play-ig", "bipars euclid", "bipars qrl"]
    assert re.search(r"z_phi .* bipars euclid -?\d\.\d\d ± \d\.\d\d; bipars qrl", text)  # its weight, logged
    chain = table_rows(text, "## Skill chaining")
    assert list(chain) == [
        "no fine-tuning", "fine-tuned, raw reward", "fine-tuned, chain reward (tdrp)", "fine-tuned, chain reward (qrl)"
    ]  # fmt: skip
    for name in ("landscape-medium", "ablation-medium", "success-medium", "chain"):
        assert (tmp_path / "results" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert re.search(r"torch 2\.13\.0", text) and "python -m bench.bench_paper --smoke" in text
    assert not (tmp_path / "cache").exists()  # --out holds everything the run made
    # the figures are kept beside the report: with the cache gone, the report is the same
    shutil.rmtree(tmp_path / "out")
    again = subprocess.run(
        [sys.executable, "-m", "bench.bench_paper", "--smoke", "--mazes", "medium", "--parts", "report",
         "--out", str(tmp_path / "out"), "--results", str(results)],
        cwd=ROOT, env={**os.environ, "TDRP_BENCH_CACHE": str(tmp_path / "cache")},
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr[-2000:]
    stamp = re.compile(r"Written by .*? on [0-9-]+ [0-9:]+ UTC")
    assert stamp.sub("", results.read_text()) == stamp.sub("", text)
    # --arms runs those rows alone and keeps the others of the record as they were
    records = tmp_path / "results" / "paper"
    before = json.loads((records / "shaping-medium.json").read_text())
    bad = subprocess.run(
        [sys.executable, "-m", "bench.bench_paper", "--smoke", "--mazes", "medium", "--parts", "shaping",
         "--arms", "bipars-euclid,nonesuch", "--out", str(tmp_path / "out"), "--results", str(results)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert bad.returncode == 2 and "--arms: no row nonesuch" in bad.stderr
    assert json.loads((records / "shaping-medium.json").read_text()) == before  # nothing ran, nothing lost
    rerun = subprocess.run(
        [sys.executable, "-m", "bench.bench_paper", "--smoke", "--mazes", "medium", "--parts", "shaping",
         "--arms", "bipars-euclid", "--out", str(tmp_path / "out"), "--results", str(results)],
        cwd=ROOT, env={**os.environ, "TDRP_BENCH_CACHE": str(tmp_path / "cache")},
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    after = json.loads((records / "shaping-medium.json").read_text())
    assert list(after) == list(before) and after["qrl"] == before["qrl"]
    assert after["bipars euclid"]["curves"] == before["bipars euclid"]["curves"]  # the same seed, the same run


def test_cached_runs_are_named_by_their_configuration(tmp_path, monkeypatch):
    """A run's cache directory comes from its TrainConfig (but the run directory) and its reward,
    never from a label: another configuration gets another directory, the same one finds its own
    whatever prefix it was made under; $TDRP_BENCH_CACHE moves the cache root."""

    def config(seed: int = 0, run_dir=tmp_path) -> TrainConfig:
        return TrainConfig(env="maze:medium", run_dir=run_dir, learner=MAZE, preset="maze", timesteps=1000, seed=seed)

    layout = MazeLayout.load("medium")
    truth = true_distance(layout, 8, "maze:medium")
    keys = [
        run_key(config(), None, tmp_path),
        run_key(config(seed=1), None, tmp_path),
        run_key(config(), truth, tmp_path),
        run_key(config(), true_distance(layout, 8, "maze:medium?distractors=0"), tmp_path),
    ]
    assert len(set(keys)) == len(keys)
    assert run_key(config(run_dir=tmp_path / "elsewhere"), true_distance(layout, 8, "maze:medium"), tmp_path) == keys[2]
    (tmp_path / "runs" / f"old-label-{keys[0]}").mkdir(parents=True)
    assert entry(tmp_path / "runs", "new-label", keys[0]).name == f"old-label-{keys[0]}"
    assert entry(tmp_path / "runs", "new-label", keys[1]).name == f"new-label-{keys[1]}"
    monkeypatch.setenv(CACHE_VARIABLE, str(tmp_path / "cache"))
    assert cache_root() == tmp_path / "cache"
    monkeypatch.delenv(CACHE_VARIABLE)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "tdrp" / "bench"  # outside the work tree: survives a checkout


class ObservedSkill:
    """A scripted skill that sees only the observation, as a trained policy does: PD control to
    the next cell on its layout's shortest path, then to the observation's desired goal."""

    def __init__(self, layout: MazeLayout):
        self.layout = layout

    def reset(self, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        xy, goal, velocity = obs[0:2], obs[2:4], obs[6:8]
        cell = self.layout.cell_at(xy)
        target = goal if cell == self.layout.goal_cell else self.layout.cell_center(self.layout.next_cell(cell))
        return np.clip(10.0 * (target - xy) - velocity, -1, 1).astype(np.float32)


def test_chain_of_two_scripted_skills_solves_the_task():
    """The chain runs skill 1 (shown the waypoint) until it arrives, then skill 2: with two skills
    that read only the observation, the full task succeeds, and the handoff happens inside the
    waypoint's success radius."""
    env = make_env(bench_paper.CHAIN_TASK)
    layout = MazeLayout.load(str(bench_paper.LAYOUTS / "medium-to-waypoint.txt"))
    first = ObservedSkill(layout)
    second = ObservedSkill(MazeLayout.load(str(bench_paper.LAYOUTS / "medium-from-waypoint.txt")))
    chain = bench_paper.ChainPolicy(first, second, layout.cell_center(layout.goal_cell))
    successes = 0
    for i in range(5):
        record = rollout(env, chain, i, episode_seed(7, i))
        successes += bool(record.success.any())
        assert chain.handoff is not None
        assert layout.cell_at(chain.handoff[:2]) == layout.goal_cell
        assert np.linalg.norm(chain.handoff[:2] - chain.target) <= 0.45
    assert successes == 5


def test_arms_pick_rows_by_label_or_slug_and_the_record_keeps_the_others():
    labels = bench_paper.shaping_labels()
    assert labels[0] == "raw" and labels[-2:] == ["bipars euclid", "bipars qrl"] and "qrl play-ig" in labels
    assert bench_paper.chosen(labels, {"tdrp-step25", "bipars qrl"}) == ["tdrp step=25", "bipars qrl"]
    assert bench_paper.chosen(labels, None) == labels
    kept = {"raw": {"a": 1}, "qrl": {"a": 2}, "an old row": {"a": 3}}
    made = {"bipars euclid": {"a": 4}, "tdrp step=25": {"a": 5}, "qrl": {"a": 6}}
    rows = bench_paper.merged(kept, made, labels)
    assert list(rows) == ["raw", "tdrp step=25", "qrl", "bipars euclid", "an old row"]  # the report's order
    assert rows["qrl"] == {"a": 6} and rows["raw"] == {"a": 1}  # made replaces kept; kept stays
    assert bench_paper.merged({}, made, labels) == made  # a whole part: what it made, as made
