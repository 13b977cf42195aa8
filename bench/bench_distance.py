"""Distance quality on the maze (issue figures), measured in one run and written to bench/out/:

for maze:medium and maze:medium?distractors=16, random-start expert data (train seed 0, 200
episodes; held-out seed 1000, 100 episodes), the encoder fitted at several steps; on the held-out
episodes: the Spearman figures, the ground-truth Spearman (zero and random velocities) and the
descent figure, each beside raw observations, plain x-y distance and the true shortest path.
Writes the landscape and embedding PNGs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from tdrp_cli.collect import CollectConfig, collect
from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.fit import FitConfig, fit_encoder
from tdrp_cli.encoder.metrics import evaluate
from tdrp_cli.envs import parse_env_spec
from tdrp_cli.viz import embedding_figure, landscape_figure

OUT = Path(__file__).resolve().parent / "out"
KEYS = ["pairs_spearman", "final_spearman", "truth_spearman_still", "truth_spearman_moving", "descent"]


def dataset(spec: str, episodes: int, seed: int, name: str) -> Path:
    path = OUT / f"{name}.mcap"
    if not path.exists():
        collect(CollectConfig(spec, path, policy="expert", episodes=episodes, seed=seed))
    return path


def run(spec: str, tag: str, steps: list[int], epochs: int) -> None:
    train = load_dataset(dataset(f"{spec}{'&' if '?' in spec else '?'}start=random", 200, 0, f"{tag}-train"))
    held = load_dataset(dataset(f"{spec}{'&' if '?' in spec else '?'}start=random", 100, 1000, f"{tag}-held"))
    maze = parse_env_spec(spec)
    print(
        f"\n{spec}: train {train.num_episodes} episodes / {train.num_steps} steps, "
        f"held-out {held.num_episodes} / {held.num_steps}"
    )
    print(f"{'':14s}" + "".join(f"{k:>22s}" for k in KEYS) + f"{'fit s':>8s}")
    encoders, raw = [], None
    for step in steps:
        started = time.perf_counter()
        encoder = fit_encoder(train, FitConfig(step=step, epochs=epochs, val_frac=0.0)).encoder
        seconds = time.perf_counter() - started
        report = evaluate(encoder, held, maze)
        raw = report
        encoders.append((f"tdrp step={step}", encoder))
        print(
            f"{'tdrp step=' + str(step):14s}"
            + "".join(f"{report['tdrp_' + k]:22.3f}" for k in KEYS)
            + f"{seconds:8.1f}"
        )
    print(f"{'raw obs':14s}" + "".join(f"{raw['raw_' + k]:22.3f}" for k in KEYS))
    print(f"{'x-y distance':14s}" + " " * 22 * 4 + f"{raw['xy_descent']:22.3f}")
    print(f"{'true distance':14s}" + " " * 22 * 4 + f"{raw['true_descent']:22.3f}")
    landscape_figure(encoders, held, maze, OUT / f"{tag}-landscape.png")
    embedding_figure(encoders, held, OUT / f"{tag}-embedding.png")
    print(f"wrote {OUT / f'{tag}-landscape.png'} and {OUT / f'{tag}-embedding.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", default="10,25,50,80")
    parser.add_argument("--epochs", type=int, default=20)
    args = parser.parse_args()
    OUT.mkdir(exist_ok=True)
    steps = [int(s) for s in args.steps.split(",")]
    run("maze:medium", "medium", steps, args.epochs)
    run("maze:medium?distractors=16", "medium-d16", steps, args.epochs)


if __name__ == "__main__":
    main()
