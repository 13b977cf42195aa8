"""Shaping judged over generated layouts (`maze:random?seed=N`) that nobody tuned the method for.

Every earlier distance and shaping figure came from two hand-made mazes. Here, over a fixed list of
generated layouts (LAYOUT_SEEDS, chosen once, disjoint from every seed used while developing the
method, never changed to get a better figure):

- distance: the default encoder (qrl) and the paper's loss (tdrp), both at step 25, fitted on the
  shipped protocol's data (EXPERT_EPISODES random-start expert episodes), judged on held-out
  episodes against the layout's ground truth: Spearman to the goal at rest and the descent
  figure, beside plain x-y distance;
- shaping: PPO (maze preset, fixed start, sparse reward) with the raw reward, the default reward
  model (qrl, `shape`'s maze preset) and the true shortest-path distance (the ceiling), one seed per
  layout (`--seeds` for more), success over the last 100 training episodes at the end, the best
  100-episode success (what `train` keeps as best.zip), and best.zip evaluated deterministically
  and sampled as training samples (`evaluate --stochastic`: the mean action of a policy whose
  training episodes succeed may press into a wall that training's noise gets it off);
- the distribution over layouts (median, worst, layouts solved), the rank correlation between each
  distance figure and the PPO outcome of the qrl arm (does the figure predict failure?), and a
  grid of landscapes with the final positions of the evaluated policies drawn on them.

Everything is cached (bench.lib.cache): an interrupted run resumes, `--parts report` rewrites the
report alone. The figures themselves are kept beside the report (`rows_store`), committed with it,
so a machine with an empty cache rewrites the same report and trains only what they lack.
`--smoke` runs it tiny (checks the code paths, not the method).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.lib.cache import cache_root, collected, digest, fitted, kept_beside, trained  # noqa: E402
from bench.lib.curves import peak  # noqa: E402
from bench.lib.markdown import head as table_head  # noqa: E402
from bench.lib.markdown import row as table_row  # noqa: E402
from bench.lib.rewards import reward_model, true_distance  # noqa: E402
from tdrp_cli.artifacts import write_text_atomically  # noqa: E402
from tdrp_cli.data.reader import load_dataset  # noqa: E402
from tdrp_cli.encoder.fit import FitConfig  # noqa: E402
from tdrp_cli.encoder.quality import spearman  # noqa: E402
from tdrp_cli.envs import make_env, parse_env_spec  # noqa: E402
from tdrp_cli.envs.maze import GOAL_NOISE, MazeLayout  # noqa: E402
from tdrp_cli.eval.maze_truth import FreeSpaceGrid, maze_observations  # noqa: E402
from tdrp_cli.eval.metrics import evaluate, goal_centres, maze_truth  # noqa: E402
from tdrp_cli.eval.plots import Landscape, plot_landscapes  # noqa: E402
from tdrp_cli.goals import goal_distance  # noqa: E402
from tdrp_cli.reward.shape import guarded  # noqa: E402
from tdrp_cli.rl.presets import MAZE, SQUASHED_NARROW, LearnerPreset  # noqa: E402
from tdrp_cli.rl.train import versions  # noqa: E402
from tdrp_cli.rollout import TrainedPolicy, episode_seed, rollout  # noqa: E402

BENCH = Path(__file__).resolve().parent
# Picked once, before any run, from a range no test or experiment had used (tests use 0..49, 3, 7,
# 11; the hand-made mazes are not generated). Never to be changed for a better figure.
LAYOUT_SEEDS = tuple(range(9001, 9011))
REWARDS = ("raw", "qrl", "true")
# An arm is a reward with a learner family: PPO as the maze preset has it, or `-squash`: with bounded actions
# (`train --squash`). The plain preset's Gaussian mean drifts past the action bounds and its policies
# end pinned to walls (measured on these layouts, README); the squashed arms measure that remedy.
SQUASHED = "-squash"
# squashed, and with a narrower initial Gaussian (log-std -1, std 0.37): squashed with SB3's std 1
# the qrl arms found little and went NaN; narrowed, a one-off qrl run on 9001 reached 100%
NARROW = "-squash-narrow"
# the narrow family with the Gaussian's mean clipped to [-2, 2] (`train --squash`'s default since
# the narrow qrl arm went NaN on 9002: its ratio overflowed with the mean far past tanh's saturation,
# tdrp_cli/policies.py); the two families above ran unclipped (--clip-mean 0)
CLIPPED = "-clip"
FAMILIES = ("", SQUASHED, NARROW, CLIPPED)
# and the qrl reward updated online on the layout's data and the policy's episodes (`train --online
# --online-method qrl`): the paper's answer to a false minimum the policy finds, in the narrow family only
ONLINE = "qrl-online"
# and the qrl reward with the encoder fitted on the demos plus random play (`collect --policy random`
# from random starts, Scale.play_episodes): the policies of the qrl arm stall in the start cell's
# corners, where the demos never go and the distance dips (the start climb, bench/LAYOUTS.md); play
# bumps into every wall, so its transitions tie the corners to their neighbours. The goals stay the
# demos' successful final states. Clipped family only.
PLAY = "qrl-play"
# and the play arm with its encoder blind to the columns no episode changes (`fit-encoder
# --ignore-episode-constants`): the play encoder reads the goal, drawn once per episode within
# the goal cell, as an episode's name, and its landscape swings with each draw (bench/LAYOUTS.md)
PLAY_IGNORING = "qrl-play-ig"
# and the demos alone, the encoder blind to the columns no episode changes: whether ignoring the
# goal draw helps without play (it did not: the start cell's corners need play's data)
QRL_IGNORING = "qrl-ig"
# and the ig play encoder's reward in potential form (`shape --form potential`): at the start of
# 9010 the play encoders' distance falls most for speed toward the goal through the wall (north),
# not along the path (east); a potential pays for progress alone, so what speed earns, stopping repays
PLAY_IG_POTENTIAL = "qrl-play-ig-pot"
# and the ig play encoder blind to the velocities too (`--ignore-columns`): a distance of position
# alone, as the true one is, so speed in any direction earns nothing
PLAY_XY = "qrl-play-xy"
VELOCITIES = ("observation[2]", "observation[3]")  # PointMaze's observation: x, y, vx, vy
# and the default reward model guarded by the data it was made from (`shape --support`): no state
# off the demos rates better than the nearest demo state, so the start cell's corners, where the
# demos never go and the distance dips, rate at least what the demo states beside them do
QRL_SUPPORT = "qrl-support"
# and the ig play reward guarded by its own data, the demos and the random play
PLAY_IG_SUPPORT = "qrl-play-ig-support"
# each play encoder's fit options beside qrl's defaults (its reward's name is its cache prefix)
PLAY_FITS = {
    PLAY: {},
    PLAY_IGNORING: {"ignore_episode_constants": True},
    PLAY_XY: {"ignore_episode_constants": True, "ignore_columns": VELOCITIES},
}
ARMS = (
    *(r + family for family in FAMILIES for r in REWARDS),
    ONLINE + NARROW,
    ONLINE + CLIPPED,
    PLAY + CLIPPED,
    PLAY_IGNORING + CLIPPED,
    QRL_IGNORING + CLIPPED,
    PLAY_IG_POTENTIAL + CLIPPED,
    PLAY_XY + CLIPPED,
    QRL_SUPPORT + CLIPPED,
    PLAY_IG_SUPPORT + CLIPPED,
)
# what the bench runs unless told: the preset as it is and `train --squash` as it is now; the
# unclipped families stay in ARMS so that their runs (the NaN diagnosis) are still reported
DEFAULT_ARMS = (*REWARDS, *(r + CLIPPED for r in REWARDS), ONLINE + CLIPPED, PLAY + CLIPPED)
_REWARD_LABELS = {
    "raw": "raw PPO",
    "qrl": "default reward model (qrl)",
    "true": "true shortest path",
    ONLINE: "qrl, updated online",
    PLAY: "qrl on demos and random play",
    PLAY_IGNORING: "qrl on demos and random play, episode constants ignored",
    QRL_IGNORING: "qrl, episode constants ignored",
    PLAY_IG_POTENTIAL: "qrl on demos and random play, episode constants ignored, potential form",
    PLAY_XY: "qrl on demos and random play, position only",
    QRL_SUPPORT: "qrl, guarded by the demos",
    PLAY_IG_SUPPORT: "qrl on demos and random play, episode constants ignored, guarded by both",
}
FAMILY_LABELS = {
    "": "",
    SQUASHED: ", squashed",
    NARROW: ", squashed, narrow start",
    CLIPPED: ", squashed, narrow start, clipped mean",
}


def family_of(arm: str) -> str:
    return next((f for f in (CLIPPED, NARROW, SQUASHED) if arm.endswith(f)), "")


def reward_of(arm: str) -> str:
    """The reward of an arm: raw, qrl, true, qrl-online or qrl-play."""
    family = family_of(arm)
    return arm[: -len(family)] if family else arm


ARM_LABELS = {arm: _REWARD_LABELS[reward_of(arm)] + FAMILY_LABELS[family_of(arm)] for arm in ARMS}


# each family's `train` settings on top of the scale's PPO preset
FAMILY_SETTINGS = {
    "": {},
    SQUASHED: {"squash": True, "clip_mean": 0.0},
    NARROW: {"squash": True, "log_std_init": -1.0, "clip_mean": 0.0},
    CLIPPED: SQUASHED_NARROW,
}


def arm_learner(arm: str, scale: Scale) -> LearnerPreset:
    return scale.ppo.with_overrides(**FAMILY_SETTINGS[family_of(arm)])


ADDED_LATER = ("play_episodes",)


@dataclass(frozen=True)
class Scale:
    layouts: tuple[int, ...] = LAYOUT_SEEDS
    size: str = ""  # extra generator options, e.g. "&rows=11&cols=11"; "": the defaults (9 x 9)
    expert_episodes: int = 200  # the shipped protocol (datasets/README.md)
    held_out: int = 50
    play_episodes: int = 200  # random-policy episodes from random starts, beside the demos (the qrl-play arm)
    steps: int = 300_000
    evaluations: int = 20
    fit_epochs: int | None = None
    ppo: LearnerPreset = MAZE

    def store_key(self) -> dict:
        """What names this scale's store of figures: every field, but a field added after runs
        were stored counts only where it differs from its default (so they stay found)."""
        return {k: v for k, v in self.__dict__.items() if not (k in ADDED_LATER and v == getattr(Scale, k))}

    @classmethod
    def smoke(cls) -> Scale:
        return cls(
            layouts=LAYOUT_SEEDS[:2],
            expert_episodes=6,
            held_out=3,
            play_episodes=2,
            steps=2048,
            evaluations=2,
            fit_epochs=2,
            ppo=MAZE.with_overrides(num_envs=2, n_steps=64, batch_size=64, n_epochs=1, net_arch=(16,)),
        )


def env_of(seed: int, scale: Scale, start: str = "fixed") -> str:
    return f"maze:random?seed={seed}{scale.size}" + ("&start=random" if start == "random" else "")


def layout_of(seed: int, scale: Scale) -> MazeLayout:
    return MazeLayout.from_spec(parse_env_spec(env_of(seed, scale)))


def training_data(root: Path, seed: int, scale: Scale) -> Path:
    """A layout's training data: random-start expert episodes (recorded once, bench.lib.cache)."""
    env = env_of(seed, scale, "random")
    return collected(root, f"layout{seed}-expert", env, "expert", scale.expert_episodes, seed=0)


def layout_data(root: Path, seed: int, scale: Scale):
    """(training data, held-out data) of a layout: random-start expert episodes."""
    held = collected(root, f"layout{seed}-held", env_of(seed, scale, "random"), "expert", scale.held_out, seed=1000)
    return load_dataset(training_data(root, seed, scale)), load_dataset(held)


def play_data(root: Path, seed: int, scale: Scale) -> Path:
    """Random play on a layout: `collect --policy random` from random starts (recorded once)."""
    env = env_of(seed, scale, "random")
    return collected(root, f"layout{seed}-play", env, "random", scale.play_episodes, seed=2000)


METHODS = ("qrl", "tdrp")  # the default encoder and the paper's loss


def encoder_of(root: Path, seed: int, data, scale: Scale, method: str, ignoring: bool = False):
    """(encoder, fit seconds) of one method on a layout's data, fitted once (bench.lib.cache); with
    `ignoring`, blind to the columns no episode changes."""
    config = FitConfig(method=method, step=25, epochs=scale.fit_epochs, ignore_episode_constants=ignoring)
    return fitted(root, f"layout{seed}-{method}" + ("-ig" if ignoring else ""), data, config)


def play_encoder_of(root: Path, seed: int, scale: Scale, play: str = PLAY, cached_only: bool = False):
    """(encoder, fit seconds) of qrl on a layout's demos and its random play, fitted once, with
    the `play` reward's fit options (PLAY_FITS; `cached_only`: None where not fitted)."""
    data = load_dataset([training_data(root, seed, scale), play_data(root, seed, scale)])
    config = FitConfig(method="qrl", step=25, epochs=scale.fit_epochs, **PLAY_FITS[play])
    return fitted(root, f"layout{seed}-{play}", data, config, cached_only)


# the qrl figures every distance row has (those of each encoder, DISTANCE_FIGURES, below)
PREDICTORS = ("qrl_descent", "qrl_goal_set_descent", "qrl_start_progress", "qrl_start_climb", "qrl_spearman_goal")
# each play arm's encoder, as its distance figures are named in a row, and the figures it is judged
# by; a distance row without one of these is made again (from the cached encoders), the play ones
# only where that play arm is run (they need its data)
PLAY_ENCODERS = {PLAY: "qrl_play", PLAY_IGNORING: "qrl_play_ig"}
PLAY_LABELS = {PLAY: "qrl + play", PLAY_IGNORING: "qrl + play, ig"}


def play_predictors(play: str) -> tuple[str, ...]:
    name = PLAY_ENCODERS[play]
    return (f"{name}_descent", f"{name}_start_climb", f"{name}_spearman_goal")


def plays_of(arms) -> list[str]:
    """The play rewards among `arms` (each needs its own encoder's figures)."""
    return [p for p in PLAY_ENCODERS if any(reward_of(a) == p for a in arms)]


# a distance row's figures from each encoder's eval-encoder report: row key suffix -> (report key,
# how the report names it)
DISTANCE_FIGURES = {
    "descent": ("encoder_descent", "descent"),
    "goal_set_descent": ("encoder_goal_set_descent", "goal-set descent"),
    "start_progress": ("encoder_start_progress", "start progress"),
    "start_climb": ("encoder_start_climb", "start climb"),
    "spearman_goal": ("encoder_truth_spearman_goal", "Spearman to the goal"),
}


def distance_row(root: Path, seed: int, scale: Scale, plays: list[str]) -> dict:
    """A layout's distance figures: qrl's and tdrp's, and those of the encoder of each play reward
    in `plays` (qrl fitted on the demos and random play). eval-encoder's goal set comes from the
    held-out episodes; the arm's reward has the demos' (they agree unless the goal draw moves phi)."""
    data, held = layout_data(root, seed, scale)
    layout = layout_of(seed, scale)
    row = {"layout": seed, "ratio": layout.path_ratio, "free_cells": len(layout.free_cells)}
    encoders = {method: encoder_of(root, seed, data, scale, method) for method in METHODS}
    for play in plays:
        encoders[PLAY_ENCODERS[play]] = play_encoder_of(root, seed, scale, play)
    for name, (encoder, seconds) in encoders.items():
        report = evaluate(encoder, held, layout)
        row |= {f"{name}_{key}": report[figure] for key, (figure, _) in DISTANCE_FIGURES.items()}
        row[f"{name}_fit_seconds"] = seconds
        row["xy_descent"], row["true_descent"] = report["xy_descent"], report["true_descent"]
    return row


def arm_online(root: Path, seed: int, arm: str, scale: Scale) -> dict:
    """`train`'s online options of an arm: qrl updates on the layout's data beside the policy's."""
    if not arm.startswith(ONLINE):
        return {}
    data = training_data(root, seed, scale)
    return {"online": True, "online_options": {"method": "qrl", "data": [str(data)]}}


def arm_reward(root: Path, seed: int, arm: str, scale: Scale):
    arm = reward_of(arm).replace(ONLINE, "qrl")
    if arm == "raw":
        return None
    data, _ = layout_data(root, seed, scale)
    env = env_of(seed, scale)
    if arm == "true":
        return true_distance(layout_of(seed, scale), data.obs.shape[1], env)
    if arm == QRL_SUPPORT:  # as `shape --support demos.mcap`
        return guarded(arm_reward(root, seed, "qrl", scale), data)
    if arm == PLAY_IG_SUPPORT:
        played = load_dataset([training_data(root, seed, scale), play_data(root, seed, scale)])
        return guarded(arm_reward(root, seed, PLAY_IGNORING, scale), played)
    if arm in (*PLAY_FITS, PLAY_IG_POTENTIAL):
        encoder, _ = play_encoder_of(root, seed, scale, PLAY_IGNORING if arm == PLAY_IG_POTENTIAL else arm)
    else:
        encoder, _ = encoder_of(root, seed, data, scale, "qrl", ignoring=arm == QRL_IGNORING)
    return reward_model(encoder, data, "potential" if arm == PLAY_IG_POTENTIAL else "paper", env)


def endings(env: str, policy: Path, episodes: int, stochastic: bool = False) -> list[dict]:
    """Deterministic (or sampled) episodes of a policy: success and final x-y of each (where a
    failure stalls)."""
    made = make_env(env)
    actor = TrainedPolicy(policy, made, stochastic)
    out = []
    for i in range(episodes):
        record = rollout(made, actor, i, episode_seed(10_000, i))
        out.append({"success": bool(record.success.any()), "xy": [float(v) for v in record.final_obs[:2]]})
    made.close()
    return out


# best.zip's evaluations, by a shaping row's field: (the run's cache file bench-<stem>.json, sampled)
EVALUATIONS = {"evaluated": ("endings", False), "sampled": ("sampled", True)}
# a shaping row's success figures: at the end, the best during the run, best.zip deterministic, sampled
FIGURES = ("final", "best", *EVALUATIONS)
# how the report names them
FIGURE_NAMES = {
    "final": "last-100-episode",
    "evaluated": "best.zip evaluated",
    "sampled": "best.zip sampled",
}


def shaping_row(root: Path, seed: int, arm: str, ppo_seed: int, scale: Scale) -> dict:
    env = env_of(seed, scale)
    run = trained(
        root,
        f"layout{seed}-{arm}-seed{ppo_seed}",
        arm_reward(root, seed, arm, scale),
        env=env,
        learner=arm_learner(arm, scale),
        **arm_online(root, seed, arm, scale),
        preset="maze",
        timesteps=scale.steps,
        seed=ppo_seed,
        checkpoint_every=scale.steps,
    )
    policy = run.best_policy if run.best_policy.exists() else run.policy
    evaluated = {}
    for key, (stem, stochastic) in EVALUATIONS.items():
        cached = run.path / f"bench-{stem}.json"
        if not cached.exists():
            # a run whose policy went NaN before any best.zip has no policy to evaluate: no success
            ends = endings(env, policy, scale.evaluations, stochastic) if policy.exists() else []
            cached.write_text(json.dumps(ends) + "\n")
        evaluated[key] = json.loads(cached.read_text())
    curve = run.read_curve()
    best, _ = peak(curve)
    return {
        "layout": seed,
        "arm": arm,
        "seed": ppo_seed,
        "final": float(curve["success_rate"][-1]) if len(curve["success_rate"]) else 0.0,
        "best": best,
        **{key: float(np.mean([e["success"] for e in ends])) if ends else 0.0 for key, ends in evaluated.items()},
        "diverged_at": json.loads(run.summary.read_text()).get("diverged_at"),
        "endings": evaluated["evaluated"],
        "run": run.path.name,
    }


def _pct(values) -> str:
    """One seed's figure, or the mean over seeds with each seed's beside it: `71% (82, 59, 72)`."""
    if len(values) == 1:
        return f"{values[0]:.0%}"
    return f"{np.mean(values):.0%} ({', '.join(f'{100 * v:.0f}' for v in values)})"


def with_unmeasured(scale: Scale, rows: dict) -> list[dict]:
    """The distance rows, and for each layout with runs but no distance row yet its layout's own
    figures alone (so a report made before the distance part has run still shows every run)."""
    measured = {d["layout"] for d in rows["distance"]}
    unmeasured = sorted({r["layout"] for r in rows["shaping"]} - measured)
    placeholders = []
    for seed in unmeasured:
        layout = layout_of(seed, scale)
        placeholders.append({"layout": seed, "ratio": layout.path_ratio, "free_cells": len(layout.free_cells)})
    order = {seed: i for i, seed in enumerate(scale.layouts)}
    return sorted(rows["distance"] + placeholders, key=lambda d: (order.get(d["layout"], len(order)), d["layout"]))


def _figure(d: dict, key: str, spec: str) -> str:
    return format(d[key], spec) if key in d else "not measured"


def encoder_figures_of(arm: str) -> str | None:
    """The name under which a distance row keeps the figures of the encoder an arm's reward is made
    from (`qrl`, `qrl_play_ig`, ...); None for an arm without one (raw, true) or whose encoder the
    distance part does not measure."""
    reward = reward_of(arm)
    if reward in (PLAY_IG_POTENTIAL, PLAY_IG_SUPPORT):
        return PLAY_ENCODERS[PLAY_IGNORING]
    if reward in PLAY_ENCODERS:
        return PLAY_ENCODERS[reward]
    return "qrl" if reward in ("qrl", ONLINE, QRL_SUPPORT) else None


def report(root: Path, scale: Scale, rows: dict, out: Path, command: str) -> None:
    """bench/LAYOUTS.md from the rows store: each layout's distance figures, each arm's success per
    layout, their distribution, the issue's targets counted, which distance figure predicts the
    PPO outcome, and the landscapes (`root`: the cache holding each layout's encoders)."""
    distances, shaping = with_unmeasured(scale, rows), rows["shaping"]
    if not distances:
        raise SystemExit(f"{out}: nothing to report: the rows store has no distance or shaping row yet")
    run = {r["arm"] for r in shaping}
    arms = [a for a in ARMS if a in run]
    runs_of = {
        (d["layout"], arm): sorted((r for r in shaping if r["layout"] == d["layout"] and r["arm"] == arm), key=_seed)
        for d in distances
        for arm in arms
    }
    text = [
        "# Shaping over generated layouts",
        "",
        f"Written by `{command}` on {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; versions: "
        + ", ".join(f"{k} {v}" for k, v in versions().items())
        + ".",
        "",
        f"Layouts: `maze:random?seed=N{scale.size}` for N in {', '.join(map(str, scale.layouts))} (picked once, "
        f"disjoint from every seed used in development). Data: {scale.expert_episodes} random-start expert "
        f"episodes per layout (the shipped datasets' protocol has 200), {scale.held_out} held out. PPO: maze "
        "preset, fixed start, "
        f"sparse reward, {scale.steps:,} env steps; success over the last 100 training episodes at the end, the best "
        f"100-episode success during the run, and best.zip evaluated on {scale.evaluations} deterministic episodes "
        f'and on {scale.evaluations} sampled as training samples (`evaluate --stochastic`; "sampled"): a policy '
        "whose mean action presses into a wall can still succeed in training, where gSDE's noise, redrawn at "
        "each rollout, moves it off. Where an arm has several seeds, a cell gives their mean and each seed's "
        "figure in brackets.",
        "",
        "Distance figures (`eval-encoder`, to the goal at rest unless named): descent, the share of the free "
        "space from which steepest descent on the distance reaches the goal cell; start climb: over the points "
        "reached from the start without the distance to the goal set rising above its start value, the deepest "
        "false minimum, how high (in units of the start's distance) the distance must rise from its floor to "
        "reach the goal by the lowest pass; 0 when from everywhere there some path to the goal only descends. "
        f"Play: qrl fitted on the demos plus {scale.play_episodes} random-policy episodes from random starts "
        "(`collect --policy random`), the goal set still the demos'. ig (`fit-encoder "
        "--ignore-episode-constants`): the encoder blind to the columns no episode changes, here the goal "
        "PointMaze draws once per episode, which the play encoders otherwise read as an episode's name.",
        "",
        "Arms: " + "; ".join(f"`{a}`: {ARM_LABELS[a]}" for a in arms) + "." if arms else "Arms: none run yet.",
        "",
        *_distance_table(distances),
        *_shaping_tables(distances, arms, runs_of),
        *_distributions(distances, arms, runs_of),
        *_targets(distances, arms, runs_of),
        *_predictions(distances, arms, runs_of),
    ]
    if arms:
        bars = out.parent / "results" / "layouts-success.png"
        bars.parent.mkdir(parents=True, exist_ok=True)
        success_figure(distances, arms, runs_of, bars)
        text += ["", f"![each arm's success on each layout, every seed a dot](results/{bars.name})"]
    measured = [d for d in distances if "qrl_descent" in d]
    if measured:  # the landscapes need each layout's encoder, fitted by the distance part
        png = out.parent / "results" / "layouts-grid.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        grid_figure(root, scale, measured, shaping, png)
        text += [
            "",
            "![landscapes of the qrl distance over every layout, with where each arm's policy ended]"
            f"(results/{png.name})",
            "",
        ]
    draws = out.parent / "results" / "layouts-goal-draws.png"
    if goal_draw_figure(root, scale, draws):
        text += [f"![the play encoders' landscape at three goal draws, and ignoring it](results/{draws.name})", ""]
    out.write_text("\n".join(text) + "\n")
    print(f"wrote {out}")


def _seed(row: dict) -> int:
    return row["seed"]


def _played_encoders(distances: list) -> list[str]:
    """The play encoders (PLAY_ENCODERS) with figures on at least one layout."""
    return [p for p, name in PLAY_ENCODERS.items() if any(f"{name}_descent" in d for d in distances)]


def _distance_table(distances: list) -> list[str]:
    plays = _played_encoders(distances)
    text = [
        "## Distance, per layout",
        "",
        *table_head(
            [
                "layout",
                "path / line",
                "qrl: Spearman to the goal",
                "qrl: descent",
                "qrl: start climb",
                *(f"{PLAY_LABELS[p]}: descent / start climb" for p in plays),
                "tdrp: descent",
                "x-y: descent",
            ]
        ),  # fmt: skip
    ]
    for d in distances:
        played = [
            f"{d[f'{name}_descent']:.2f} / {d[f'{name}_start_climb']:.2f}"
            if f"{name}_descent" in d
            else ("not fitted" if "qrl_descent" in d else "not measured")
            for name in (PLAY_ENCODERS[p] for p in plays)
        ]
        text.append(
            table_row(
                [
                    d["layout"], f"{d['ratio']:.2f}", _figure(d, "qrl_spearman_goal", ".3f"),
                    _figure(d, "qrl_descent", ".2f"), _figure(d, "qrl_start_climb", ".2f"), *played,
                    _figure(d, "tdrp_descent", ".2f"), _figure(d, "xy_descent", ".2f"),
                ]
            )
        )  # fmt: skip
    return text


def _shaping_tables(distances: list, arms: list, runs_of: dict) -> list[str]:
    """The last-100-episode success of every arm on every layout (one glance), then each arm's
    four figures on each layout."""
    if not arms:
        return []
    text = [
        "",
        "## Shaping, per layout",
        "",
        "Success over the last 100 training episodes:",
        "",
        *table_head(["layout", *(f"`{a}`" for a in arms)]),
    ]
    for d in distances:
        cells = [_pct([r["final"] for r in runs_of[(d["layout"], a)]]) if runs_of[(d["layout"], a)] else "not run"
                 for a in arms]  # fmt: skip
        text.append(table_row([d["layout"], *cells]))
    text += [
        "",
        "Each run's figures (end: the last 100 training episodes; best: the best 100 during the run; "
        "evaluated and sampled: best.zip's episodes):",
        "",
        *table_head(["layout", "arm", "seeds", "end", "best", "evaluated", "sampled"]),
    ]
    for d in distances:
        for arm in arms:
            runs = runs_of[(d["layout"], arm)]
            if not runs:
                continue
            nan = [f"NaN at {r['diverged_at'] // 1000}k" for r in runs if r.get("diverged_at") is not None]
            figures = [_pct([r[k] for r in runs]) if all(k in r for r in runs) else "-" for k in FIGURES]
            seeds = ", ".join(str(r["seed"]) for r in runs) + (f" ({', '.join(nan)})" if nan else "")
            text.append(table_row([d["layout"], f"`{arm}`", seeds, *figures]))
    return text


def _per_layout(distances: list, runs_of: dict, arm: str, key: str) -> np.ndarray:
    """An arm's `key` figure (evaluated, final) per layout, the mean over seeds; NaN where not run."""
    return np.array([np.mean([r.get(key, np.nan) for r in runs_of[(d["layout"], arm)]] or [np.nan]) for d in distances])


def _seed_spread(runs_of: dict, key: str) -> float:
    """The widest max - min of `key` over the seeds of one arm on one layout, among those run with
    3 seeds or more (NaN if none): how far apart seeds alone put a figure."""
    groups = [[r[key] for r in runs if key in r] for runs in runs_of.values()]
    spreads = [max(v) - min(v) for v in groups if len(v) >= 3]
    return max(spreads) if spreads else float("nan")


# the success figures that measure the policy training measured: the last 100 training episodes,
# and best.zip sampled as training samples
SUCCESS_FIGURES = ("final", "sampled")
# what a descent figure must reach, and a climb stay below, to count as good on a layout
GOOD_DESCENT, GOOD_CLIMB, SOLVED = 0.9, 0.01, 0.5


def _distributions(distances: list, arms: list, runs_of: dict) -> list[str]:
    """Each distance figure and each arm's success over the layouts: median, worst, how many good."""
    text = [
        "",
        "## Distribution over layouts",
        "",
        *table_head(["figure", "layouts", "median", "worst", "good on"]),
    ]
    encoders = [("qrl", "qrl"), *((PLAY_ENCODERS[p], PLAY_LABELS[p]) for p in _played_encoders(distances))]
    for name, label in (*encoders, ("tdrp", "tdrp"), ("xy", "x-y")):
        for suffix in ("descent", "start_climb"):
            values = [d[f"{name}_{suffix}"] for d in distances if f"{name}_{suffix}" in d]
            if not values:
                continue
            if suffix == "descent":
                cells = [f"{np.median(values):.2f}", f"{min(values):.2f}",
                         f"{sum(v >= GOOD_DESCENT for v in values)} (>= {GOOD_DESCENT})"]  # fmt: skip
            else:
                cells = [f"{np.median(values):.3f}", f"{max(values):.3f}",
                         f"{sum(v < GOOD_CLIMB for v in values)} (< {GOOD_CLIMB})"]  # fmt: skip
            text.append(table_row([f"{label}: {DISTANCE_FIGURES[suffix][1]}", len(values), *cells]))
    for arm in arms:
        for key in (*SUCCESS_FIGURES, "evaluated"):
            values = _per_layout(distances, runs_of, arm, key)
            done = values[~np.isnan(values)]
            if len(done):
                text.append(
                    table_row(
                        [f"`{arm}`: {FIGURE_NAMES[key]} success", len(done), f"{np.median(done):.0%}",
                         f"{done.min():.0%}", f"{int((done >= SOLVED).sum())} (solved, >= {SOLVED:.0%})"]
                    )
                )  # fmt: skip
    spread = {key: _seed_spread(runs_of, key) for key in FIGURE_NAMES}
    if any(np.isfinite(v) for v in spread.values()):
        text += [
            "",
            "Seed-to-seed spread (the widest max - min of one arm on one layout over its seeds, where an arm "
            f"has 3 or more): last-100-episode {spread['final']:.0%}, best.zip evaluated {spread['evaluated']:.0%}, "
            f"sampled {spread['sampled']:.0%}. A difference inside it is not a result.",
        ]
    return text


def _separated(runs_of: dict, layout: int, above: str, below: str, key: str) -> bool:
    """Whether every seed of arm `above` beats every seed of arm `below` on a layout, each with 3
    seeds or more: a difference that seeds alone did not make."""
    a, b = ([r[key] for r in runs_of.get((layout, arm), []) if key in r] for arm in (above, below))
    return len(a) >= 3 and len(b) >= 3 and min(a) > max(b)


def _targets(distances: list, arms: list, runs_of: dict) -> list[str]:
    """Issue 17's shaping targets counted for each learned-reward arm against the raw and the
    true-distance arm of its learner family, on the layouts where all three ran."""
    learned = [a for a in arms if reward_of(a) not in ("raw", "true")]
    layouts = np.array([d["layout"] for d in distances])
    rows = []
    for arm in learned:
        family = family_of(arm)
        if "raw" + family not in arms or "true" + family not in arms:
            continue
        for key in (*SUCCESS_FIGURES, "evaluated"):
            ours, raw, true = (_per_layout(distances, runs_of, a, key) for a in (arm, "raw" + family, "true" + family))
            ok = ~np.isnan(ours) & ~np.isnan(raw) & ~np.isnan(true)
            if not ok.any():
                continue
            weak, solvable = ok & (raw < SOLVED), ok & (true > 0)
            apart = sum(_separated(runs_of, lay, arm, "raw" + family, key) for lay in layouts[weak])
            rows.append(
                table_row(
                    [
                        f"`{arm}`", FIGURE_NAMES[key], int(ok.sum()), int(weak.sum()),
                        int((ours[weak] > raw[weak]).sum()), apart, int(solvable.sum()),
                        int((ours[solvable] >= 0.5 * true[solvable]).sum()),
                    ]
                )
            )  # fmt: skip
    if not rows:
        return []
    return [
        "",
        "## Against the targets",
        "",
        "On the layouts where the arm, raw PPO and the true distance of the same learner family all ran (means "
        "over seeds): where raw PPO stays below 50%, on how many the arm is above it, and on how many every "
        "seed of it is above every seed of raw (3 seeds or more each); where the true distance succeeds at all, "
        "on how many the arm reaches half of its success or more.",
        "",
        *table_head(
            [
                "arm",
                "success",
                "layouts",
                "raw below 50% on",
                "above raw on",
                "every seed above raw's on",
                "true above 0% on",
                "half of true or more on",
            ]
        ),  # fmt: skip
        *rows,
    ]


def _predictions(distances: list, arms: list, runs_of: dict) -> list[str]:
    """How well each distance figure of an arm's own encoder predicts the arm's success: the rank
    correlation over layouts (Spearman), with each success figure."""
    rows = []
    for arm in arms:
        name = encoder_figures_of(arm)
        if name is None:
            continue
        for key in ("evaluated", *SUCCESS_FIGURES):
            success = _per_layout(distances, runs_of, arm, key)
            ok = ~np.isnan(success) & np.array([f"{name}_descent" in d for d in distances], dtype=bool)
            if ok.sum() < 3:
                continue
            if np.ptp(success[ok]) == 0:
                cells = [f"undefined: {success[ok][0]:.0%} on every layout"] * len(DISTANCE_FIGURES)
            else:
                cells = []
                for suffix in DISTANCE_FIGURES:
                    values = np.array([d.get(f"{name}_{suffix}", np.nan) for d in distances])[ok]
                    cells.append(f"{spearman(values, success[ok]):.2f}" if not np.isnan(values).any() else "-")
            rows.append(table_row([f"`{arm}`", FIGURE_NAMES[key], int(ok.sum()), *cells]))
    text = ["", "## Does a distance figure predict the outcome?", ""]
    if not rows:
        return [*text, "Not yet: a rank correlation needs 3 layouts or more measured where a learned reward ran."]
    return [
        *text,
        "The rank correlation over layouts (Spearman) between each figure of the arm's own encoder and the "
        "arm's success: a figure that predicts failure ranks with it (descent positively, the climb "
        "negatively).",
        "",
        *table_head(["arm", "success", "layouts", *(label for _, label in DISTANCE_FIGURES.values())]),
        *rows,
    ]


def success_figure(distances: list, arms: list, runs_of: dict, path: Path) -> None:
    """Each arm's last-100-episode success on each layout: a bar at the mean over seeds, each
    seed a dot on it (the spread is the point: one seed is no result)."""
    layouts = [d["layout"] for d in distances]
    width = 0.8 / len(arms)
    fig, ax = plt.subplots(figsize=(max(7.0, 1.1 * len(layouts) * (1 + len(arms) / 6)), 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, arm in enumerate(arms):
        x = np.arange(len(layouts)) + (k - (len(arms) - 1) / 2) * width
        seeds = [[r["final"] for r in runs_of[(lay, arm)]] for lay in layouts]
        means = [np.mean(v) if v else np.nan for v in seeds]
        ax.bar(x, means, width, color=colours[k % len(colours)], alpha=0.75, label=ARM_LABELS[arm])
        for xi, values in zip(x, seeds, strict=True):
            ax.plot([xi] * len(values), values, "o", color="black", ms=2.5)
    ax.set_xticks(np.arange(len(layouts)), [str(lay) for lay in layouts])
    ax.set_xlabel("layout (maze:random?seed=N)")
    ax.set_ylabel("success, last 100 training episodes")
    ax.set_ylim(0, 1.02)
    ax.set_title("PPO on each generated layout: the mean over seeds (bar) and each seed (dot)", fontsize=10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def grid_figure(root: Path, scale: Scale, distances: list, shaping: list, path: Path) -> None:
    """The qrl distance to the goal over each layout, with the final positions of the evaluated
    policies of each arm (a filled marker: success, hollow: failure)."""
    count = len(distances)
    cols = min(count, 5)
    rows = -(-count // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows + 1.2), squeeze=False)
    for ax in axes.flat[count:]:
        ax.axis("off")
    markers = {
        "raw": ("o", "white"),
        "qrl": ("s", "red"),
        "true": ("^", "gold"),
        "raw-squash": ("o", "silver"),
        "qrl-squash": ("s", "magenta"),
        "true-squash": ("^", "orange"),
        ONLINE + NARROW: ("D", "lime"),
        "raw" + NARROW: ("o", "grey"),
        "qrl" + NARROW: ("s", "cyan"),
        "true" + NARROW: ("^", "yellowgreen"),
        ONLINE + CLIPPED: ("D", "springgreen"),
        PLAY + CLIPPED: ("X", "red"),
        PLAY_IGNORING + CLIPPED: ("X", "purple"),
        QRL_IGNORING + CLIPPED: ("P", "purple"),
        PLAY_IG_POTENTIAL + CLIPPED: ("v", "purple"),
        PLAY_XY + CLIPPED: ("X", "lime"),
        QRL_SUPPORT + CLIPPED: ("h", "blue"),
        PLAY_IG_SUPPORT + CLIPPED: ("h", "purple"),
        "raw" + CLIPPED: ("P", "black"),
        "qrl" + CLIPPED: ("P", "blue"),
        "true" + CLIPPED: ("P", "darkorange"),
    }
    for ax, d in zip(axes.flat, distances, strict=False):
        seed = d["layout"]
        layout = layout_of(seed, scale)
        data, held = layout_data(root, seed, scale)
        encoder, _ = encoder_of(root, seed, data, scale, "qrl")
        grid = FreeSpaceGrid(layout)
        truth = maze_truth(encoder, goal_centres(encoder, held), grid, held, np.random.default_rng(0))
        image = np.full(grid.free.shape, np.nan)
        values = truth.distance_goal
        image[tuple(grid.pixels.T)] = (values - values.min()) / (np.ptp(values) or 1.0)
        r, c = layout.shape
        extent = (-c / 2, c / 2, -r / 2, r / 2)
        ax.imshow(image, extent=extent, cmap="viridis_r", origin="upper", interpolation="nearest")
        walls = np.array([[ch == "#" for ch in line] for line in layout.rows], float)
        ax.imshow(np.ma.masked_where(walls == 0, walls), extent=extent, cmap="Greys", vmin=0, vmax=1.2, origin="upper")
        ax.scatter(*grid.goal_xy, s=150, c="gold", marker="*", edgecolors="black", zorder=5)
        start = layout.cell_center(layout.start_cells[0])
        ax.scatter(*start, s=60, c="cyan", marker="D", edgecolors="black", zorder=5)
        for row in shaping:
            if row["layout"] != seed:
                continue
            marker, colour = markers[row["arm"]]
            for end in row["endings"]:
                ax.scatter(
                    *end["xy"],
                    s=28,
                    marker=marker,
                    edgecolors=colour,
                    linewidths=1.2,
                    zorder=6,
                    facecolors=colour if end["success"] else "none",
                )
        ax.set_title(f"layout {seed}: descent {d['qrl_descent']:.2f}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        "qrl distance to the goal at rest per layout (bright: near the goal); start: cyan diamond, goal: star; "
        "where each arm's best policy ended its deterministic evaluation episodes (filled: success)",
        fontsize=9,
    )
    ran = [a for a in ARMS if any(r["arm"] == a for r in shaping)]
    handles = [
        plt.Line2D([], [], ls="", marker=markers[a][0], markeredgecolor=markers[a][1], markerfacecolor="none")
        for a in ran
    ]
    fig.legend(handles, [f"{a}: {ARM_LABELS[a]}" for a in ran], loc="lower center", fontsize=8, ncol=2, frameon=False)
    fig.tight_layout(rect=(0, 0.03 * (1 + len(ran) // 2), 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


# the layout whose play encoders the goal-draw picture compares, and the draws it shows (the cell's
# centre, then two corners of the square PointMaze draws from)
GOAL_DRAW_LAYOUT = 9009
GOAL_DRAWS = ((0.0, 0.0), (-1.0, 1.0), (1.0, -1.0))


def goal_draw_figure(root: Path, scale: Scale, path: Path) -> bool:
    """The play encoder's distance to its goal set (the demos', as the arm's reward has it) at
    three goal draws, above the same for the encoder that ignores the draw; False, drawing
    nothing, unless both are fitted."""
    seed = GOAL_DRAW_LAYOUT
    if seed not in scale.layouts:
        return False
    found = [play_encoder_of(root, seed, scale, play, cached_only=True) for play in (PLAY, PLAY_IGNORING)]
    if any(f is None for f in found):
        return False
    data, _ = layout_data(root, seed, scale)
    layout = layout_of(seed, scale)
    grid = FreeSpaceGrid(layout)
    start = layout.cell_center(layout.start_cells[0])
    panels = []
    for name, (encoder, _) in zip(("qrl + play", "qrl + play, ig"), found, strict=True):
        centres = goal_centres(encoder, data)
        for offset in GOAL_DRAWS:
            goal = grid.goal_xy + GOAL_NOISE * np.array(offset)
            still = maze_observations(
                data.meta.obs_names, grid.xy, np.zeros_like(grid.xy), goal, np.random.default_rng(0)
            )
            values = goal_distance(encoder.encode(still), centres)
            title = f"{name}, goal at ({goal[0]:+.2f}, {goal[1]:+.2f}): climb {grid.climb_from(values, start):.2f}"
            panels.append(Landscape(title, values, descent=grid.descent_fraction(values)))
    plot_landscapes(
        grid,
        panels,
        path,
        f"layout {seed}: the distance to the demos' goal set, at rest, for three draws of the goal within its "
        "cell (PointMaze draws it per episode)\ntop: qrl on demos and random play; bottom: the same ignoring "
        "the columns no episode changes (fit-encoder --ignore-episode-constants)",
        columns=len(GOAL_DRAWS),
    )
    return True


def rows_store(results: Path, scale: Scale, root: Path) -> Path:
    """This scale's figures (a layout's distance figures, a run's success and endings), kept beside
    the report (bench.lib.cache.kept_beside): the bench runs only what they lack."""
    return kept_beside(results, f"layouts-rows-{digest(scale.store_key(), root)}.json")


def _saved(store: Path, rows: dict, kind: str, replace: set = frozenset()) -> dict:
    """`rows` with its newest row of `kind` merged into the store as it is on disk now (another
    process may be filling other arms of the same store), written under a temporary name; rows
    on disk whose key is in `replace` give way to this process's."""
    on_disk = json.loads(store.read_text()) if store.exists() else {"distance": [], "shaping": []}
    key = (lambda r: r["layout"]) if kind == "distance" else (lambda r: (r["layout"], r["arm"], r["seed"]))
    on_disk[kind] = [r for r in on_disk[kind] if key(r) not in replace or r in rows[kind]]
    known = {key(r) for r in on_disk[kind]}
    on_disk[kind] += [r for r in rows[kind] if key(r) not in known]
    store.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomically(store, json.dumps(on_disk, indent=1))
    return on_disk


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.bench_layouts", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--parts", default="distance,shaping,report")
    parser.add_argument("--arms", default=",".join(DEFAULT_ARMS), help=f"Comma-separated, of {', '.join(ARMS)}.")
    parser.add_argument("--seeds", default="0", help="PPO seeds, comma-separated (e.g. 0,1,2).")
    parser.add_argument("--layouts", default=None, help="A subset of the layout seeds, comma-separated.")
    parser.add_argument("--out", type=Path, default=cache_root() / "layouts", help="Cache (bench.lib.cache).")
    parser.add_argument("--results", type=Path, default=BENCH / "LAYOUTS.md")
    parser.add_argument("--smoke", action="store_true", help="Everything tiny: checks the code paths, not the method.")
    args = parser.parse_args()
    scale = Scale.smoke() if args.smoke else Scale()
    chosen = [int(s) for s in args.layouts.split(",")] if args.layouts else list(scale.layouts)
    parts = set(args.parts.split(","))
    args.out.mkdir(parents=True, exist_ok=True)
    command = ("python -m bench.bench_layouts " + shlex.join(sys.argv[1:])).strip()
    store = rows_store(args.results, scale, args.out)
    rows = json.loads(store.read_text()) if store.exists() else {"distance": [], "shaping": []}
    if "distance" in parts:
        # a row from before a figure was added is made again (from the cached encoders: seconds)
        plays = plays_of(args.arms.split(","))
        needed = {*PREDICTORS, *(f for p in plays for f in play_predictors(p))}
        stale = {r["layout"]: r for r in rows["distance"] if r["layout"] in chosen and not needed <= set(r)}
        rows["distance"] = [r for r in rows["distance"] if r["layout"] not in stale]
        done = {r["layout"] for r in rows["distance"]}
        for seed in chosen:
            if seed not in done:  # a row made again keeps the play figures it had
                had = [p for p in PLAY_ENCODERS if p not in plays and play_predictors(p)[0] in stale.get(seed, {})]
                rows["distance"].append(distance_row(args.out, seed, scale, [*plays, *had]))
                rows = _saved(store, rows, "distance", replace=set(stale))
                print(json.dumps(rows["distance"][-1]), flush=True)
    if "shaping" in parts:
        # a row from before a figure was added is made again (from the cached run: its evaluation only)
        stale = {
            (r["layout"], r["arm"], r["seed"])
            for r in rows["shaping"]
            if r["layout"] in chosen and r["arm"] in args.arms.split(",") and not set(FIGURES) <= set(r)
        }
        rows["shaping"] = [r for r in rows["shaping"] if (r["layout"], r["arm"], r["seed"]) not in stale]
        done = {(r["layout"], r["arm"], r["seed"]) for r in rows["shaping"]}
        for ppo_seed in (int(s) for s in args.seeds.split(",")):
            for seed in chosen:
                for arm in args.arms.split(","):
                    if (seed, arm, ppo_seed) not in done:
                        rows["shaping"].append(shaping_row(args.out, seed, arm, ppo_seed, scale))
                        rows = _saved(store, rows, "shaping", replace=stale)
                        row = rows["shaping"][-1]
                        print(
                            f"layout {seed} {arm} seed {ppo_seed}: end {row['final']:.0%} best {row['best']:.0%} "
                            f"eval {row['evaluated']:.0%} sampled {row['sampled']:.0%}",
                            flush=True,
                        )
    if "report" in parts:
        report(args.out, scale, rows, args.results, command)


if __name__ == "__main__":
    main()
