"""Distance quality on mazes (issue figures), every method measured in one run (`python -m
bench.bench_distance`), to the benchmarks' cache root (the user cache directory, or $TDRP_BENCH_CACHE):

for maze:medium and maze:detour (start beside the goal, behind a long wall), each also with
distractors=16: random-start expert data (train seed 0, 200 episodes; held-out seed 1000, 100
episodes); the paper's loss at a few steps and the stitched shortest-path objective (qrl). On the
held-out episodes: the Spearman figures, the ground truth (to the goal at rest and to the goal
set) and both descent figures, beside raw observations, plain x-y distance and the true shortest
path. Writes a landscape PNG per maze and distance.json there.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bench.lib.cache import cache_root, collected
from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.fit import FitConfig, fit_encoder
from tdrp_cli.envs import parse_env_spec
from tdrp_cli.eval.metrics import evaluate
from tdrp_cli.eval.viz import landscape_figure

OUT = cache_root()
KEYS = [
    ("pairs_spearman", "pairs"),
    ("truth_spearman_goal", "truth goal"),
    ("descent", "descent"),
    ("truth_spearman_still", "truth set"),
    ("truth_spearman_moving", "set moving"),
    ("goal_set_descent", "set descent"),
]
MAZES = {
    "medium": "maze:medium",
    "medium-d16": "maze:medium?distractors=16",
    "detour": "maze:detour",
    "detour-d16": "maze:detour?distractors=16",
}


def dataset(spec: str, episodes: int, seed: int, name: str) -> Path:
    return collected(OUT, name, spec, policy="expert", episodes=episodes, seed=seed)


def arms(steps: list[int], methods: list[str]) -> list[tuple[str, FitConfig]]:
    out = []
    for method in methods:
        for step in steps if method == "tdrp" else [25]:
            out.append((f"{method} step={step}", FitConfig(method=method, step=step, val_frac=0.0)))
    return out


def run(tag: str, spec: str, configs: list[tuple[str, FitConfig]]) -> dict:
    random_start = f"{spec}{'&' if '?' in spec else '?'}start=random"
    train = load_dataset(dataset(random_start, 200, 0, f"{tag}-train"))
    held = load_dataset(dataset(random_start, 100, 1000, f"{tag}-held"))
    maze = parse_env_spec(spec)
    print(
        f"\n{spec}: train {train.num_episodes} episodes / {train.num_steps} steps, "
        f"held-out {held.num_episodes} / {held.num_steps}",
        flush=True,
    )
    print(f"{'':16s}" + "".join(f"{label:>12s}" for _, label in KEYS) + f"{'fit s':>8s}")
    results, encoders, report = {}, [], {}
    for label, config in configs:
        started = time.perf_counter()
        encoder = fit_encoder(train, config).encoder
        seconds = time.perf_counter() - started
        report = evaluate(encoder, held, maze)
        encoders.append((label, encoder))
        results[label] = {key: report[f"encoder_{key}"] for key, _ in KEYS} | {"fit_seconds": seconds}
        cells = "".join(f"{report['encoder_' + k]:12.3f}" for k, _ in KEYS)
        print(f"{label:16s}" + cells + f"{seconds:8.1f}", flush=True)
    results["raw obs"] = {key: report[f"raw_{key}"] for key, _ in KEYS}
    print(f"{'raw obs':16s}" + "".join(f"{report['raw_' + k]:12.3f}" for k, _ in KEYS))
    results["x-y distance"] = {"descent": report["xy_descent"]}
    results["true distance"] = {"descent": report["true_descent"]}
    print(f"{'x-y distance':16s}" + " " * 24 + f"{report['xy_descent']:12.3f}")
    print(f"{'true distance':16s}" + " " * 24 + f"{report['true_descent']:12.3f}")
    landscape_figure(encoders, held, maze, OUT / f"{tag}-landscape.png")
    print(f"wrote {OUT / f'{tag}-landscape.png'}")
    return results


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_distance", description=__doc__)
    parser.add_argument("--steps", default="25,50", help="Steps of the paper's loss.")
    parser.add_argument("--methods", default="tdrp,qrl")
    parser.add_argument("--mazes", default=",".join(MAZES))
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    configs = arms([int(s) for s in args.steps.split(",")], args.methods.split(","))
    results = {tag: run(tag, MAZES[tag], configs) for tag in args.mazes.split(",")}
    (OUT / "distance.json").write_text(json.dumps(results, indent=1))
    print(f"wrote {OUT / 'distance.json'}")


if __name__ == "__main__":
    main()
