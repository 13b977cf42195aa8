"""The paper's comparisons as one rerunnable benchmark (`make bench-paper`, or from the project root
`python -m bench.bench_paper`), written to bench/RESULTS.md.

On maze:medium and maze:detour, each also with 16 distractor dims (MAZES; random-start expert
data: 200 training episodes, seed 0; 100 held-out episodes, seed 1000):

1. distance quality of every encoder method (the paper's loss, its step ablation 10/30/50/80,
   qrl, vae, contrastive, identity, mlr, dreamer; and qrl on the demos plus random play, PLAY_ARMS),
   held out, with the ground truth and descent figures;
2. PPO success against env steps, several seeds, for raw reward and each method's reward model
   (paper form, lambda * d(s_0) = 0.5, goals = the training data's successful final states), and
   BiPaRS (`train --shaping bipars`) learning the weight of two given shapings: the raw-state
   Euclidean distance to those goal states (the paper's naive shaping) and qrl's reward model;
3. skill chaining on maze:medium split at a waypoint cell (the paper's Figure 7): skill 1 goes
   from the start to the waypoint, skill 2 from the waypoint to the goal; skill 1 is fine-tuned
   with the chain reward (centres: skill 2's successful initial states) or without it (raw reward,
   same steps), and the chain (skill 1 until it reaches the waypoint, then skill 2) is evaluated
   on the full task.

`--arms` runs some rows of the distance and shaping parts alone (labels, or their slugs such as
`tdrp-step25` and `bipars-euclid`) and keeps the other rows of that part's record as they were.

Every part caches its datasets, encoders and runs under --out (default: the cache root's paper/,
see bench.lib.cache), keyed by their configuration, so an interrupted run resumes; its figures go
beside the report (`results/paper/`, committed with it), from which `--parts report` rewrites
RESULTS.md and its PNGs, on a machine whose cache is empty too. `--smoke` runs everything tiny (the test).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.lib.cache import cache_root, collected, curve_and_seconds, kept_beside, trained  # noqa: E402
from bench.lib.cache import fitted as cached_fit  # noqa: E402
from bench.lib.curves import at, final_weights, first_reach, on_grid, reach_cell, seeds_cell, weights_cell  # noqa: E402
from bench.lib.markdown import head as table_head  # noqa: E402
from bench.lib.markdown import row as table_row  # noqa: E402
from bench.lib.rewards import reward_model, true_distance  # noqa: E402
from tdrp_cli.data.reader import Dataset, load_dataset  # noqa: E402
from tdrp_cli.encoder.fit import FitConfig  # noqa: E402
from tdrp_cli.encoder.model import Encoder  # noqa: E402
from tdrp_cli.encoder.objectives import METHODS as OBJECTIVES  # noqa: E402
from tdrp_cli.envs import make_env, parse_env_spec  # noqa: E402
from tdrp_cli.envs.maze import GOAL_NOISE, SUCCESS_RADIUS, MazeLayout  # noqa: E402
from tdrp_cli.eval.metrics import evaluate  # noqa: E402
from tdrp_cli.reward.model import RewardModel  # noqa: E402
from tdrp_cli.rl.presets import MAZE  # noqa: E402
from tdrp_cli.rl.run_dir import RunDir  # noqa: E402
from tdrp_cli.rl.train import versions  # noqa: E402
from tdrp_cli.rollout import TrainedPolicy, episode_seed, rollout  # noqa: E402

BENCH = Path(__file__).resolve().parent
# the paper's maze and the detour (a wall between start and goal, where x-y distance lies most), each
# with and without 16 distractor dims (the four; `--mazes` picks some)
MAZES = {
    "medium": "maze:medium",
    "medium-d16": "maze:medium?distractors=16",
    "detour": "maze:detour",
    "detour-d16": "maze:detour?distractors=16",
}
ABLATION = (10, 30, 50, 80)
SHAPING_STEP = 25  # the paper's step for the maze's shorter episodes (mean 134 steps): see the README
METHODS = tuple(OBJECTIVES)  # every `fit-encoder --method`, in the order the command lists them
KEYS = [
    ("pairs_spearman", "pairs"),
    ("final_spearman", "to final"),
    ("truth_spearman_goal", "truth goal"),
    ("descent", "descent"),
    ("truth_spearman_still", "truth set"),
    ("goal_set_descent", "set descent"),
]
# qrl fitted on the demos plus random play from random starts, blind to the columns no episode changes
# (`fit-encoder demos.mcap play.mcap --ignore-episode-constants`): the recipe that held on the generated
# layouts (bench/LAYOUTS.md), where the demos-only distance dips in the corners the demos never visit
# and reads the goal draw as an episode's name. Measured here on the mazes the defaults were chosen on.
PLAY_ARMS = {"qrl play-ig": {"ignore_episode_constants": True}}
# BiPaRS (rl/bipars.py) with each given shaping f: (label, the encoder arm whose reward model it
# is given, --bipars-f). f = euclid reads only that model's raw goal states (identity's: no fit).
BIPARS_ARMS = (("bipars euclid", "identity", "euclid"), ("bipars qrl", "qrl", "model"))
LAYOUTS = BENCH / "layouts"
SKILL1 = f"maze:{LAYOUTS / 'medium-to-waypoint.txt'}"  # start cell -> waypoint cell (row 3, column 4)
SKILL2 = f"maze:{LAYOUTS / 'medium-from-waypoint.txt'}"  # waypoint cell -> goal cell
CHAIN_TASK = "maze:medium"


@dataclass(frozen=True)
class Scale:
    """How big a run is: the full benchmark, or a smoke run that exercises every code path."""

    train_episodes: int = 200
    held_episodes: int = 100
    epochs: int | None = None  # None: each method's default
    seeds: int = 3
    steps: int = 300_000
    skill_steps: int = 150_000
    finetune_steps: int = 50_000
    chain_episodes: int = 100
    play_episodes: int = 200  # random-policy episodes from random starts, beside the demos (PLAY_ARMS)

    @classmethod
    def smoke(cls) -> Scale:
        return cls(12, 6, 1, 1, 1_024, 1_024, 1_024, 4, play_episodes=4)


# ---------------------------------------------------------------- data and encoders


def dataset(out: Path, spec: str, episodes: int, seed: int, name: str, policy: str = "expert") -> Dataset:
    """The dataset of that CollectConfig (cached under `out`; `name` is its readable prefix)."""
    return load_dataset(collected(out, name, spec, policy, episodes, seed))


def random_start(spec: str) -> str:
    return f"{spec}{'&' if '?' in spec else '?'}start=random"


def method_arms() -> list[tuple[str, str, int]]:
    """(label, method, step): every method once at the shaping step, fitted on the demos."""
    return [(f"{m} step={SHAPING_STEP}" if m == "tdrp" else m, m, SHAPING_STEP) for m in METHODS]


def reward_arms() -> list[tuple[str, str, int]]:
    """The encoders whose reward models the shaping part trains with: each method's, and qrl on
    demos and play."""
    return method_arms() + [(label, "qrl", SHAPING_STEP) for label in PLAY_ARMS]


def encoder_arms() -> list[tuple[str, str, int]]:
    """Every encoder of the distance part: the reward arms', then the step ablation."""
    return reward_arms() + [(f"tdrp step={s}", "tdrp", s) for s in ABLATION]


def slug(label: str) -> str:
    """A row's label as a name: `tdrp step=25` -> `tdrp-step25`."""
    return label.replace(" ", "-").replace("=", "")


def run_name(tag: str, label: str) -> str:
    """The readable prefix of a maze's encoder or PPO run in the cache: `medium-tdrp-step25`."""
    return f"{tag}-{slug(label)}"


def shaping_labels() -> list[str]:
    """Every row of the shaping part, in the report's order."""
    return ["raw", *(a[0] for a in reward_arms()), *(a[0] for a in BIPARS_ARMS)]


def chosen(labels: list[str], arms: set[str] | None) -> list[str]:
    """The labels `--arms` names (by label or slug), all of them without it."""
    return labels if arms is None else [label for label in labels if label in arms or slug(label) in arms]


def merged(kept: dict, made: dict, order: list[str]) -> dict:
    """A part's record: the rows just made, and the rows kept from before where none was made, in
    the report's order (a row the order does not know goes last)."""
    rows = kept | made
    return {label: rows[label] for label in [*order, *rows] if label in rows} if kept else made


def fitted(
    out: Path, name: str, data: Dataset, method: str, step: int, scale: Scale, **options
) -> tuple[Encoder, float]:
    """The encoder fitted on `data` (cached under `out` with its fit time); `options`: FitConfig's others."""
    config = FitConfig(method=method, step=step, val_frac=0.0, epochs=scale.epochs, **options)
    return cached_fit(out, name, data, config)


def arm_encoder(out: Path, tag: str, arm: tuple[str, str, int], demos: Dataset, scale: Scale) -> tuple[Encoder, float]:
    """An encoder arm's (label, method, step) encoder on a maze: on its `demos`, or for a PLAY_ARMS
    one on its demos and its random play (`play_episodes` random-policy episodes from random starts)."""
    label, method, step = arm
    if label not in PLAY_ARMS:
        return fitted(out, run_name(tag, label), demos, method, step, scale)
    play = collected(out, f"{tag}-play", random_start(MAZES[tag]), "random", scale.play_episodes, 2000)
    data = load_dataset([*demos.shards, play])
    return fitted(out, run_name(tag, label), data, method, step, scale, **PLAY_ARMS[label])


# ---------------------------------------------------------------- part 1: distance quality


def distance_part(out: Path, tag: str, scale: Scale, arms: set[str] | None = None) -> dict:
    spec = MAZES[tag]
    train_data = dataset(out, random_start(spec), scale.train_episodes, 0, f"{tag}-train")
    held = dataset(out, random_start(spec), scale.held_episodes, 1000, f"{tag}-held")
    maze = parse_env_spec(spec)
    rows: dict[str, dict] = {}
    encoders: dict[str, Encoder] = {}
    print(f"\n[distance] {spec}: train {train_data.num_steps} steps, held-out {held.num_steps}", file=sys.stderr)
    chosen_arms = [arm for arm in encoder_arms() if chosen([arm[0]], arms)]
    if not chosen_arms:  # --arms names shaping rows only
        return {}
    for arm in chosen_arms:
        label = arm[0]
        encoder, seconds = arm_encoder(out, tag, arm, train_data, scale)
        encoders[label] = encoder
        report = evaluate(encoder, held, maze)
        rows[label] = {key: report[f"encoder_{key}"] for key, _ in KEYS} | {"fit_seconds": seconds}
        print(f"  {label:18s} descent {rows[label]['descent']:.3f}  fit {seconds:.0f} s", file=sys.stderr)
    rows["raw obs"] = {key: report[f"raw_{key}"] for key, _ in KEYS}
    rows["x-y distance"] = {"descent": report["xy_descent"]}
    rows["true distance"] = {"descent": report["true_descent"]}
    from tdrp_cli.eval.viz import landscape_figure

    methods = [a[0] for a in method_arms()]
    ablation = [f"tdrp step={s}" for s in ABLATION]
    for kind, labels in (("landscape", methods), ("ablation", ablation)):
        if all(label in encoders for label in labels):  # else the figure drawn with all of them stays
            labels = labels + [label for label in PLAY_ARMS if label in encoders and kind == "landscape"]
            landscape_figure([(m, encoders[m]) for m in labels], held, maze, out / f"{kind}-{tag}.png")
    return rows


# ---------------------------------------------------------------- part 2: shaping


def ppo(
    out: Path, name: str, env: str, seed: int, steps: int, reward=None, init: Path | None = None, **shaping
) -> RunDir:
    """One PPO run (cached under `out`): its run directory. `shaping`: TrainConfig's shaping fields
    (a BiPaRS run's)."""
    return trained(
        out, f"{name}-seed{seed}", reward, env=env, learner=MAZE, preset="maze", timesteps=steps, seed=seed,
        checkpoint_every=steps, init_policy=init, **shaping,
    )  # fmt: skip


def shaping_part(out: Path, tag: str, scale: Scale, arms: set[str] | None = None) -> dict:
    spec = MAZES[tag]
    train_data = dataset(out, random_start(spec), scale.train_episodes, 0, f"{tag}-train")
    labels = chosen(shaping_labels(), arms)
    models: dict[str, RewardModel] = {}

    by_label = {arm[0]: arm for arm in reward_arms()}

    def model_of(label: str) -> RewardModel:
        if label not in models:  # goals: the demos' successful final states, whatever the encoder saw
            encoder = arm_encoder(out, tag, by_label[label], train_data, scale)[0]
            models[label] = reward_model(encoder, train_data, "paper", spec)
        return models[label]

    runs: list[tuple[str, RewardModel | None, dict]] = [("raw", None, {})] if "raw" in labels else []
    for label, _, _ in reward_arms():
        if label in labels:
            runs.append((label, model_of(label), {}))
    for label, given, f in BIPARS_ARMS:
        if label in labels:
            shaping = {"shaping": "bipars", "bipars_options": {"f": f}}
            runs.append((label, model_of(given), shaping))
    rows = {}
    print(f"\n[shaping] {spec}: PPO {scale.steps:,} steps, {scale.seeds} seeds", file=sys.stderr)
    for label, model, shaping in runs:
        curves, seconds, weights = [], [], []
        for seed in range(scale.seeds):
            run = ppo(out, run_name(tag, label), spec, seed, scale.steps, model, **shaping)
            curve, run_seconds = curve_and_seconds(run)
            curves.append(curve)
            seconds.append(run_seconds)
            if shaping:
                weights.append(final_weights(run.progress))
        marks = [m for m in (50_000, 100_000, 300_000) if m <= scale.steps] or [scale.steps]
        rows[label] = {
            "success": {str(m): [at(c, m) for c in curves] for m in marks},
            "to_80": [first_reach(c) for c in curves],
            "seconds": seconds,
            "curves": [
                {"timesteps": c["timesteps"].tolist(), "success_rate": c["success_rate"].tolist()} for c in curves
            ],
            **({"weights": weights} if weights else {}),
        }
        final = rows[label]["success"][str(marks[-1])]
        print(f"  {label:18s} {np.mean(final):.0%} ({'/'.join(f'{s:.0%}' for s in final)})", file=sys.stderr)
    return rows


# ---------------------------------------------------------------- part 3: skill chaining


class ChainPolicy:
    """Skill 1 toward the waypoint, then skill 2 once the point is within the success radius.

    Skill 1 was trained where the desired goal in the observation is the waypoint, so it is shown
    the waypoint (drawn with PointMaze's own goal noise, per episode); skill 2 sees the task's goal.
    The dynamics do not depend on the goal, so this is the chain run in the full task.
    """

    def __init__(self, first, second, waypoint: np.ndarray):
        self.first, self.second, self.waypoint = first, second, waypoint
        self.name = "chain"

    def reset(self, seed: int) -> None:
        self.target = self.waypoint + np.random.default_rng([seed, 0xC4A1]).uniform(-GOAL_NOISE, GOAL_NOISE, 2)
        self.handoff: np.ndarray | None = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.handoff is None and np.linalg.norm(obs[:2] - self.target) <= SUCCESS_RADIUS:
            self.handoff = obs.copy()
        if self.handoff is None:
            shown = obs.copy()
            shown[2:4] = self.target  # desired_goal
            return self.first.act(shown)
        return self.second.act(obs)


def evaluate_chain(first: Path, second: Path, episodes: int, distance: RewardModel) -> dict:
    """Chain success on the full task, how often skill 1 hands over, and the handoff states'
    speed and distance to skill 2's initial set (the paper's Figure 7b)."""
    env = make_env(CHAIN_TASK)
    layout = MazeLayout.load(str(LAYOUTS / "medium-to-waypoint.txt"))
    chain = ChainPolicy(TrainedPolicy(first, env), TrainedPolicy(second, env), layout.cell_center(layout.goal_cell))
    success, handoffs = [], []
    for i in range(episodes):
        record = rollout(env, chain, i, episode_seed(20_000, i))
        success.append(bool(record.success.any()))
        if chain.handoff is not None:
            handoffs.append(chain.handoff)
    env.close()
    states = np.array(handoffs).reshape(-1, env.observation_space.shape[0])
    return {
        "chain_success": float(np.mean(success)),
        "handoff_rate": len(handoffs) / episodes,
        "handoff_speed": float(np.linalg.norm(states[:, 6:8], axis=1).mean()) if len(states) else float("nan"),
        "handoff_distance": float(distance.distance(states).mean()) if len(states) else float("nan"),
    }


def chain_part(out: Path, scale: Scale) -> dict:
    layout1 = MazeLayout.load(str(LAYOUTS / "medium-to-waypoint.txt"))
    layout2 = MazeLayout.load(str(LAYOUTS / "medium-from-waypoint.txt"))
    skill1_data = dataset(out, random_start(SKILL1), scale.train_episodes, 0, "skill1-train")
    encoders = {m: fitted(out, f"skill1-{m}", skill1_data, m, SHAPING_STEP, scale)[0] for m in ("tdrp", "qrl")}
    obs_dim = skill1_data.obs.shape[1]
    rows: dict[str, list[dict]] = {}
    print(f"\n[chain] {CHAIN_TASK} via the waypoint cell, {scale.seeds} seeds", file=sys.stderr)
    for seed in range(scale.seeds):
        # The given skills, trained with the true shortest-path distance (skills are not the subject).
        second = ppo(out, "skill2", SKILL2, seed, scale.skill_steps, true_distance(layout2, obs_dim, SKILL2))
        first = ppo(out, "skill1", SKILL1, seed, scale.skill_steps, true_distance(layout1, obs_dim, SKILL1))
        # Skill 2's initial set: the starts of its successful runs (its expert's if it never succeeds).
        runs = dataset(out, SKILL2, 50, 3000 + seed, f"skill2-runs-seed{seed}", str(second.policy))
        source = "skill 2 policy"
        if runs.episode_success.sum() < 5:
            runs, source = dataset(out, SKILL2, 50, 3000 + seed, f"skill2-expert-seed{seed}"), "skill 2 expert"
        chain_rewards = {m: reward_model(e, runs, "paper", SKILL1, "initial") for m, e in encoders.items()}
        arms = {
            "no fine-tuning": first.policy,
            "fine-tuned, raw reward": ppo(
                out, "finetune-raw", SKILL1, seed, scale.finetune_steps, None, first.policy
            ).policy,
            **{
                f"fine-tuned, chain reward ({m})": ppo(
                    out, f"finetune-chain-{m}", SKILL1, seed, scale.finetune_steps, r, first.policy
                ).policy
                for m, r in chain_rewards.items()
            },
        }
        for label, policy in arms.items():
            result = evaluate_chain(policy, second.policy, scale.chain_episodes, chain_rewards["qrl"])
            result["initial_states_from"] = source
            rows.setdefault(label, []).append(result)
            print(f"  seed {seed} {label:32s} chain {result['chain_success']:.0%}", file=sys.stderr)
    return rows


# ---------------------------------------------------------------- report


def fmt(value: float) -> str:
    return "-" if value is None or np.isnan(value) else f"{value:.3f}"


def success_figure(rows: dict, title: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8.5, 4.2))
    steps = max(max(c["timesteps"][-1] for c in row["curves"]) for row in rows.values())
    for i, (label, row) in enumerate(rows.items()):
        grid, ys = on_grid(row["curves"], steps)
        colour, style = f"C{i % 10}", ("-", "--", ":")[i // 10 % 3]  # past ten arms the colours repeat
        ax.plot(grid, ys.mean(0), label=label, color=colour, linestyle=style)
        ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.08, color=colour)
    ax.set(xlabel="env steps", ylabel="success rate (last 100 episodes)", title=title, ylim=(-0.02, 1.02))
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes, off the curves
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def chain_figure(rows: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    labels = list(rows)
    for ax, key, name in zip(
        axes,
        ("chain_success", "handoff_distance"),
        ("chain success (full task)", "handoff distance to skill 2's initial set (qrl)"),
        strict=True,
    ):
        values = [[r[key] for r in rows[label]] for label in labels]
        ax.bar(range(len(labels)), [np.nanmean(v) for v in values], color="#9ab")
        for i, v in enumerate(values):
            ax.plot([i] * len(v), v, "ko", ms=4)
        ax.set_xticks(range(len(labels)), [label.replace(", ", ",\n") for label in labels], fontsize=7)
        ax.set_title(name, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def compute_hours(results: dict) -> float:
    seconds = 0.0
    for name, rows in results.items():
        for row in rows.values():
            if name.startswith("distance"):
                seconds += row.get("fit_seconds", 0.0)
            elif name.startswith("shaping"):
                seconds += sum(row["seconds"])
    return seconds / 3600


def records_of(results_path: Path) -> Path:
    """Each part's figures (`<part>-<maze>.json`) and the commands that made them, kept beside the
    report (bench.lib.cache.kept_beside), so a machine with an empty cache rewrites the same report."""
    return kept_beside(results_path, "paper")


def shaping_section(tag: str, rows: dict, figures: Path) -> list[str]:
    """The report's PPO table of a maze, BiPaRS's weights under it, and its success figure."""
    marks = list(next(iter(rows.values()))["success"])
    lines = [
        f"## PPO shaped by each reward model, {MAZES[tag]}",
        "",
        "Success over the last 100 training episodes (mean, then per seed); env steps to first reach 80%.",
        "",
        *table_head(["reward", *(f"@{int(m) // 1000}k" for m in marks), "to 80%", "run s"], numeric=True),
    ]
    for label, row in rows.items():
        success = [seeds_cell(row["success"][m]) for m in marks]
        lines.append(table_row([label, *success, reach_cell(row["to_80"]), f"{np.mean(row['seconds']):.0f}"]))
    weighted = {label: row["weights"] for label, row in rows.items() if "weights" in row}
    if weighted:
        lines += [
            "",
            "BiPaRS's learned weight z_phi (starting at 1: the given shaping as it is) at its last "
            "update, mean and spread over that rollout's states, per seed: "
            + "; ".join(f"{label} " + weights_cell(weights) for label, weights in weighted.items())
            + ". bipars euclid: f is the raw-state Euclidean distance to the goal states; "
            "bipars qrl: f is qrl's reward model's shaping (z = 1 is the qrl row).",
        ]
    success_figure(rows, f"{MAZES[tag]}: PPO, sparse reward + shaping", figures / f"success-{tag}.png")
    lines += ["", f"![success {tag}](results/success-{tag}.png)", ""]
    return lines


def write_report(out: Path, results_path: Path, figures: Path, command: str) -> None:
    records = records_of(results_path)
    results = {p.stem: json.loads(p.read_text()) for p in sorted(records.glob("*.json"))}
    figures.mkdir(parents=True, exist_ok=True)
    lines = [
        "# The paper's comparisons, measured",
        "",
        f"Written by `{command}` on {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')} from the runs cached "
        f"in its `--out` directory, on {platform.machine()} with {os.cpu_count()} cores and no GPU. "
        f"The encoder fits and PPO runs of the distance and shaping parts took {compute_hours(results):.1f} h "
        "(fit s and run s below are each "
        "one's wall time, under whatever else ran on the machine).",
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + ".",
        "",
    ]
    if (records / "commands.txt").exists():
        made = [f"`{line}`" for line in (records / "commands.txt").read_text().splitlines() if line.strip()]
        lines += ["The runs were made by " + "; ".join(made) + ".", ""]
    for tag in MAZES:
        if f"distance-{tag}" in results:
            rows = results[f"distance-{tag}"]
            lines += [
                f"## Distance quality, {MAZES[tag]} (held out)",
                "",
                "Spearman of embedding distance against steps apart (pairs in an episode, and to the final state); "
                "against the true shortest-path distance to the goal at rest (truth goal) and to the goal set; "
                "descent: fraction of free-space grid points from which steepest descent reaches within half a "
                "cell of the goal (set)."
                + (" With distractors, descents are means over 5 noise draws." if "d16" in tag else ""),
                "",
                *table_head(["encoder", *(label for _, label in KEYS), "fit s"], numeric=True),
            ]
            for label, row in rows.items():
                fit = row.get("fit_seconds")
                cells = [fmt(row.get(k, float("nan"))) for k, _ in KEYS]
                lines.append(table_row([label, *cells, "" if fit is None else f"{fit:.0f}"]))
            for kind in ("landscape", "ablation"):
                if (out / f"{kind}-{tag}.png").exists():  # drawn by the distance part, in the cache
                    (figures / f"{kind}-{tag}.png").write_bytes((out / f"{kind}-{tag}.png").read_bytes())
                if (figures / f"{kind}-{tag}.png").exists():  # or kept from an earlier report
                    lines += ["", f"![{kind} {tag}](results/{kind}-{tag}.png)"]
            lines.append("")
        if f"shaping-{tag}" in results:
            lines += shaping_section(tag, results[f"shaping-{tag}"], figures)
    if "chain" in results:
        rows = results["chain"]
        lines += [
            "## Skill chaining on maze:medium via a waypoint cell",
            "",
            "Skill 1: start cell to the waypoint (row 3, column 4); skill 2: waypoint to the goal; both "
            "trained first with the true shortest-path distance. Skill 1 is then fine-tuned, or not; the "
            "chain is evaluated on maze:medium (deterministic actions). Handoff: the state where skill 1 "
            "reaches the waypoint; its speed, and its qrl distance to the centres of skill 2's initial set.",
            "",
            *table_head(
                ["skill 1", "chain success", "handoff rate", "handoff speed", "handoff distance"], numeric=True
            ),
        ]
        for label, runs in rows.items():
            lines.append(
                table_row(
                    [
                        label, seeds_cell([r["chain_success"] for r in runs]),
                        seeds_cell([r["handoff_rate"] for r in runs]),
                        f"{np.nanmean([r['handoff_speed'] for r in runs]):.2f}",
                        f"{np.nanmean([r['handoff_distance'] for r in runs]):.2f}",
                    ]
                )
            )  # fmt: skip
        sources = sorted({r["initial_states_from"] for runs in rows.values() for r in runs})
        lines += ["", f"Skill 2's initial states from: {', '.join(sources)}.", ""]
        chain_figure(rows, figures / "chain.png")
        lines += ["![chain](results/chain.png)", ""]
    results_path.write_text("\n".join(lines))
    print(f"wrote {results_path}", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.bench_paper", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--parts", default="distance,shaping,chain,report")
    parser.add_argument("--mazes", default=",".join(MAZES))
    parser.add_argument(
        "--arms", default=None,
        help="Rows of the distance and shaping parts to run (labels or slugs, comma-separated); the "
        "record keeps the others. Default: all.",
    )  # fmt: skip
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--steps", type=int, default=None, help="PPO steps of the shaping part.")
    parser.add_argument("--out", type=Path, default=cache_root() / "paper", help="Cache and results (bench.lib.cache).")
    parser.add_argument("--results", type=Path, default=BENCH / "RESULTS.md")
    parser.add_argument("--smoke", action="store_true", help="Everything tiny: checks the code paths, not the method.")
    args = parser.parse_args()
    scale = Scale.smoke() if args.smoke else Scale()
    if args.seeds is not None or args.steps is not None:
        from dataclasses import replace

        scale = replace(scale, seeds=args.seeds or scale.seeds, steps=args.steps or scale.steps)
    parts = set(args.parts.split(","))
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python -m bench.bench_paper " + shlex.join(sys.argv[1:])
    records = records_of(args.results)
    records.mkdir(parents=True, exist_ok=True)
    if parts - {"report"}:  # the report names the invocations that made its runs
        with open(records / "commands.txt", "a") as stream:
            stream.write(command.strip() + "\n")
    arms = set(args.arms.split(",")) if args.arms else None
    orders = {"distance": lambda: [a[0] for a in encoder_arms()], "shaping": shaping_labels}
    known = {name for order in orders.values() for label in order() for name in (label, slug(label))}
    if arms is not None and arms - known:
        parser.error(
            f"--arms: no row {', '.join(sorted(arms - known))}; rows: {', '.join(map(slug, shaping_labels()))}"
            f" and the ablation's {', '.join(slug(f'tdrp step={s}') for s in ABLATION)}"
        )
    for tag in args.mazes.split(","):
        for part, run in (("distance", distance_part), ("shaping", shaping_part)):
            if part in parts:
                path = records / f"{part}-{tag}.json"
                kept = json.loads(path.read_text()) if arms is not None and path.exists() else {}
                rows = merged(kept, run(args.out, tag, scale, arms), orders[part]())
                if rows:
                    path.write_text(json.dumps(rows, indent=1))
    if "chain" in parts:
        (records / "chain.json").write_text(json.dumps(chain_part(args.out, scale), indent=1))
    if "report" in parts:
        write_report(args.out, args.results, args.results.parent / "results", command.strip())
    print(args.results.read_text() if "report" in parts else "")


if __name__ == "__main__":
    main()
