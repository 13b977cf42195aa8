"""robosuite, the paper's own domain: does a reward model from `tdrp shape` make a manipulation task
learn faster than its sparse reward? (The paper's Figure 4, on this machine.)

Per task: expert demonstrations recorded by `collect` (the scripted expert) from perturbed starts
(`initialization_noise`, radians on the robot's initial joints), the default encoder
(qrl, step 25) fitted on them, its goal set, and a reward model (lambda from the paper's Table 2
on Door, else lambda * d(s_0) = 0.5 as for the maze: `TABLE_2_HERE`). Arms, each a `train` run:

- SAC with the sparse reward, with the reward model, and with robosuite's hand-written dense reward
  (`reward_shaping=True`): a reward learned from demos against one written by hand;
- PPO (the paper's Table 3 preset) with the sparse reward and with the reward model;
- SAC with a reward model from the paper's loss (`--method tdrp`), and from the paper's other
  baselines (mlr, dreamer; BiPaRS on PPO), one seed each;
- on Door, the reward models tried on the way to the one that opened the door (README): the model
  updated online (Algorithm 1), qrl fitted on the demos beside random play from their starts, on
  the object state alone, with the gripper's opening. The tasks after Door run the issue's arms
  with the reward model in the recipe that worked there (`ARMS_AFTER_DOOR`), and arms of their own
  for what failed there (`MADE_AFTER_DOOR`, which Door does not run).

Figures: success over the last 100 training episodes at 100k / 200k / 300k env steps (each seed,
then the mean), env steps to the first success, to 50% and to 80% (the target), deterministic
evaluation of the best and of the final policy, env steps/s and SAC's gradient updates/s (each
run's latest stretch, from its progress.csv). Every demo set, encoder, run
and evaluation is cached (bench.lib.cache, keyed by its configuration; `$TDRP_BENCH_CACHE` moves
the cache), so an interrupted bench resumes where it stopped and `--parts report` rewrites the
report alone, from whatever has finished. Each run's figures and each stall line's distances are
also kept beside the report (`results/`, committed): a machine whose cache is empty rewrites the
same report from them, fitting nothing and recording no demos. `--smoke` runs everything tiny: it checks the code
paths, not the method.

Budget: the arms as listed do not fit the 12 hours of this 2-core machine that the bench was
given. SAC with one gradient step per env step ran at about 40 env steps/s per run with two runs
sharing the 2 cores (28 to 31 over runs that shared them with a third run and the tests; the
guarded reward model's share of a step is small since its nearest-neighbour search went to one
BLAS product), so a 300k-step run takes 2 to 3 hours and Door's three SAC arms at 3 seeds alone
would take about 20. The seed loop is outermost (seed 0 of every arm, then seed
1, ...), and the runs are started Door's SAC arms first (`--arms sac-model,sac-dense,sac-sparse`),
then PPO's (about 35 minutes each, at 150 env steps/s); a second and third seed only for an arm
whose first seed gets anywhere, and Lift and the three smaller tasks after that. By 2026-12-24 the
41 runs in the run record had taken about 65 run-hours (9.35M env steps at each run's own env
steps/s, summed over the record, and about 4 more for five early runs that recorded no speed;
two or three runs at a time; an earlier count of 45 took a resumed run's last stretch for its
whole): Door's (the recipe with its demos at 3 seeds, the paper's loss, and robosuite's dense
reward to the horizon to 202k, among them), Lift's (PPO's two arms and the three with demos in
SAC's batches among them), TwoArmPegInHole's recipe and sparse arm (to 49k), NutAssemblySquare's
recipe, and Wipe's recipe, potential, absorbing and sparse arms.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import shlex
import sys
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.lib.cache import cache_root, collected, fitted, kept_beside, run_entry, trained  # noqa: E402
from bench.lib.curves import at, final_weights, on_grid, seeds_cell, weights_cell  # noqa: E402
from bench.lib.markdown import head as table_head  # noqa: E402
from bench.lib.markdown import row as table_row  # noqa: E402
from bench.lib.stalls import Stall, TaskProgress, demos_stall, stall_figure, stall_of  # noqa: E402
from tdrp_cli.artifacts import write_text_atomically  # noqa: E402
from tdrp_cli.data.reader import Dataset, load_dataset  # noqa: E402
from tdrp_cli.encoder.fit import FitConfig, named_columns  # noqa: E402
from tdrp_cli.envs import parse_env_spec  # noqa: E402
from tdrp_cli.eval.policy import evaluate_policy  # noqa: E402
from tdrp_cli.goals import make_goals  # noqa: E402
from tdrp_cli.reward.model import RewardModel  # noqa: E402
from tdrp_cli.reward.presets import start_scaled_lambda  # noqa: E402
from tdrp_cli.reward.shape import guarded  # noqa: E402
from tdrp_cli.rl.presets import PAPER, SAC_ROBOSUITE, SQUASHED_NARROW, LearnerPreset  # noqa: E402
from tdrp_cli.rl.run_dir import RunDir  # noqa: E402
from tdrp_cli.rl.train import versions  # noqa: E402

BENCH = Path(__file__).resolve().parent
TASKS = ("Door", "Lift", "NutAssemblySquare", "Wipe", "TwoArmPegInHole")
# The paper's other tasks, after Door and Lift: the reward model against the sparse reward, SAC,
# one seed, a smaller budget.
SMALLER = {"NutAssemblySquare", "Wipe", "TwoArmPegInHole"}
# The tasks whose lambda is the paper's Table 2: Door, where with qrl on the object state it puts
# lambda * d(s_0) at 0.35 and opened the door. Table 2's values are the paper's encoder's scale:
# with qrl they put Wipe's at 0.058, NutAssemblySquare's at 0.022 and TwoArmPegInHole's at 0.0017,
# 6 to 200 times weaker than Door's, so the other tasks take the maze's rule, lambda * d(s_0) = 0.5
# (README).
TABLE_2_HERE = ("Door",)
# The reward model the tasks after Door run: the recipe that opened the door (qrl on the object
# state, guarded by the demos), after the full state's qrl parked SAC at a false minimum each time
# (README); the arms Door ran to find it are Door's alone.
RECIPE = "sac-model-object-support"
# Each task's arms after Door (Door runs every arm): on Lift the set, with the reward model
# in that recipe for SAC and PPO, and the paper's loss in it too; on the smaller tasks the reward
# model and the sparse reward.
ARMS_AFTER_DOOR = {
    "Lift": (
        RECIPE,
        "sac-sparse",
        "sac-dense-horizon",
        "ppo-model-object-support",
        "ppo-sparse",
        "sac-model-object-support-tdrp",
        # the recipe's Lift policy (1 to 3% success from its first at 91k to 300k env steps) hovers
        # 5 to 10 cm above the cube with its fingers shut and never lifts it: the object state
        # holds no finger, so a grasp earns nothing until the cube rises. Door's seed did worse
        # with the opening read (README); a grasp is most of Lift. Measured: the fingers open and
        # the hover comes down to 3 to 4 cm by 200k, 3% at 300k (README)
        "sac-model-object-grip-support",
        # its policies come within 2 to 4 cm of the cube and no closer; one in five knocked the cube
        # aside, which the guard rated at 2.0 to 2.85 times the start's distance (the unguarded
        # distance 0.6 to 1.0): the clean demos never move the cube but to lift it, so a brush
        # against it is off their tube. From demos with action noise, the same knock rates at 0.7
        # to 1.1 and the hovers at 0.33 to 0.38 of the start instead of 0.54 to 0.58 (README).
        # Measured: 1%, 2%, 1% at 100k/200k/300k, 0 of 20 deterministic: level with the sparse reward
        "sac-model-object-grip-noisy-support",
        # its hovers are downhill to the cube, but by a quarter of the hand-written reward's slope there
        "sac-model-object-grip-noisy-support-steep",
        # the recipe with the demos in half of every batch: the critic sees the grasp and the lift,
        # and what they earn, before the policy finds them
        "sac-model-object-support-demos",
        # and the demos with the sparse reward alone (RLPD's own set-up): what the reward model adds
        "sac-sparse-demos",
        "sac-model-object-support-demos-layernorm",
    ),
    **{task: (RECIPE, "sac-sparse") for task in SMALLER},
    "Wipe": (
        RECIPE,
        "sac-sparse",
        "sac-model-object-support-potential",
        "sac-model-object-support-absorbing",
        "sac-model-object-support-absorbing-demos",
    ),
}


@dataclass(frozen=True)
class Arm:
    key: str  # cache prefix and report id
    label: str
    algo: str  # ppo | sac
    reward: str  # sparse | dense | a reward model (ENCODER_OF's keys: model, model-play, model-object, ...)
    seeds: int | None = None  # None: the task's seeds
    online: bool = False  # the encoder keeps training on the demos and the policy's episodes (Algorithm 1)
    support: bool = False  # the reward model's distance guarded by the demos' states (`shape --support`)
    bipars: str | None = None  # `train --shaping bipars --bipars-f` with this f (PPO only): z_phi learns its weight
    squash: bool = False  # PPO as `train --squash --log-std-init -1` (the maze's remedy, SQUASHED_NARROW)
    # with robosuite's dense reward (no other: with them a success always ends the episode), whether
    # a success ends the episode (`terminate_on_success`, said explicitly: its default follows the
    # reward); robosuite's own episodes run to the horizon
    dense_ends_at_success: bool = False
    # lambda set so that lambda * d(s_0) is this (`shape --lambda`); None: the task's rule (Table 2
    # on the tasks of TABLE_2_HERE, else START_SHAPING)
    start_shaping: float | None = None
    # the shaping formula (`shape --form`): `potential` or `absorbing` where the env ends episodes at
    # a failure, since the paper's r - lambda * d(s') charges every step, so ending an episode early pays
    form: str = "paper"
    # `train --demos`: half of every SAC batch drawn from the task's expert demos (the ones its
    # encoder is fitted on), their recorded sparse rewards shaped as the policy's
    demos: bool = False
    critic_layer_norm: bool = False  # SAC's Q networks with LayerNorm (`train --critic-layer-norm`)


ARMS = (
    Arm("sac-model", "SAC, reward model (qrl)", "sac", "model"),
    # the offline model's Door policy parks at a false minimum the demos never visit (README): online
    # updates on the policy's own episodes are the paper's answer, measured right after it
    Arm("sac-model-online", "SAC, reward model (qrl), updated online", "sac", "model", seeds=1, online=True),
    # the same false minimum answered offline: random play from the demos' own starts shows qrl
    # where the arm goes when it leaves the demos, and that no path leads back (README)
    Arm("sac-model-play", "SAC, reward model (qrl on demos and random play)", "sac", "model-play", seeds=1),
    # the same false minimum answered by what the distance sees: the parked policies hold the wrist
    # joint at its limit (-2.90 rad; the nearest demo state's -1.34), a posture no demo takes, which
    # qrl extrapolates to as progress; fitted on the task's object state alone (door, handle and
    # their offsets from the gripper), it rates those parked states at 97-102% of their start's
    # distance (qrl 48-53%, play 28-36%; README)
    Arm("sac-model-object", "SAC, reward model (qrl on the object state)", "sac", "model-object", seeds=1),
    # and each parked state is off the demos (4.13 normalised units from the nearest demo state,
    # against 1.17 between demos): guarded by the demos' states (`shape --support`), no state rates
    # better than the nearest demo state, and the object arm's parked states rate at 120-127% of
    # their start's distance instead of 18-55%; its seed 0 opened the door from 37k env steps, the
    # first reward-model arm to, so it runs every seed (README)
    Arm(
        "sac-model-object-support",
        "SAC, reward model (qrl on the object state, guarded by the demos)",
        "sac",
        "model-object",
        support=True,
    ),
    # seed 1 of that arm ended its 300k steps at 43%: its failing episodes turn the handle (1.3-1.4
    # rad, the demos' 1.4-1.5) with the fingers open (0.078 apart; the demos close them on it,
    # 0.045) and press it down, never pulling, at 16-33% of the start's distance. The object state
    # does not hold the fingers, so closing them on the handle earns nothing until the door moves;
    # this encoder reads the gripper's opening beside it (README)
    Arm(
        "sac-model-object-grip-support",
        "SAC, reward model (qrl on the object state and the gripper's opening, guarded by the demos)",
        "sac",
        "model-object-grip",
        support=True,
    ),
    # the same, fitted on and guarded by demos recorded with action noise (DEMO_ACTION_NOISE): the
    # guard's tube covers the states beside the demos' path and the way back from them
    Arm(
        "sac-model-object-grip-noisy-support",
        "SAC, reward model (qrl on the object state and the gripper's opening, from noisy demos, guarded by them)",
        "sac",
        "model-object-grip-noisy",
        seeds=1,
        support=True,
    ),
    # its hovers are not a minimum of its reward: from each of its final policy's stall states, the
    # gripper moved straight to the cube never raises the guarded distance (0.84 to 0.66 from 2.5 cm
    # above it), but at lambda * d(s_0) = 0.5 being at the cube rather than 2.5 cm above it pays
    # 0.027 more a step, where robosuite's hand-written reaching term pays 0.11 more (1 - tanh(10 d),
    # over 2.25): the same reward model four times steeper (README)
    Arm(
        "sac-model-object-grip-noisy-support-steep",
        "SAC, reward model (qrl on the object state and the gripper's opening, from noisy demos, guarded by them), "
        "lambda * d(s_0) = 2",
        "sac",
        "model-object-grip-noisy",
        seeds=1,
        support=True,
        start_shaping=2.0,
    ),
    # Wipe ends an episode when the arm breaks a contact rule (random actions: 61 steps median), and
    # the recipe's policy learned to end each one in 8 steps: r - lambda * d(s') charges about 0.5 a
    # step at the start, ending the episode charges nothing more. Potential-based shaping (Ng et al.
    # 1999) pays lambda * (d(s) - gamma * d(s')): it sums to lambda * (d(s_0) - gamma^T d(s_T)) over
    # an episode, so an episode ended far from the goal costs its distance there, and one ended at
    # the goal costs nothing; the same reward model otherwise (README)
    Arm(
        "sac-model-object-support-potential",
        "SAC, reward model (qrl on the object state, guarded by the demos), potential-based",
        "sac",
        "model-object",
        seeds=1,
        support=True,
        form="potential",
    ),
    # that arm no longer ended its episodes early, and learned nothing more: potential shaping makes
    # Q(s, a) - Phi(s), Phi independent of the action, so once SAC's critic has learned it the
    # actor's gradient is the sparse reward's (README). The absorbing form keeps the paper's pull at
    # every step and charges an episode ended at a failure lambda * d(s_T) / (1 - gamma), as if it
    # stayed where it ended: ending is never cheaper than standing still
    Arm(
        "sac-model-object-support-absorbing",
        "SAC, reward model (qrl on the object state, guarded by the demos), failures absorbing",
        "sac",
        "model-object",
        seeds=1,
        support=True,
        form="absorbing",
    ),
    # the recipe with the task's demos in half of every batch (`train --demos`, RLPD's symmetric
    # sampling): the critic learns what the demos' grasp and lift earn before the policy finds them.
    # Seed 0 reached 96% at 178k on Lift, the first robosuite figure past the target: 3 seeds
    Arm(
        "sac-model-object-support-demos",
        "SAC, reward model (qrl on the object state, guarded by the demos), demos in its batches",
        "sac",
        "model-object",
        seeds=3,
        support=True,
        demos=True,
    ),
    # the same with LayerNorm in the critics (`train --critic-layer-norm`, RLPD's remedy for Q
    # extrapolating on actions only the demos took): seed 0 without it fell from 96% at 190k to
    # 10% at 200k-205k and climbed back to 97% by 215k
    Arm(
        "sac-model-object-support-demos-layernorm",
        "SAC, reward model (qrl on the object state, guarded by the demos), demos in its batches, "
        "LayerNorm in its critics",
        "sac",
        "model-object",
        seeds=1,
        support=True,
        demos=True,
        critic_layer_norm=True,
    ),
    # the absorbing arm's policy came to the table and wiped 1 marker of 100: along the demos the
    # distance falls only as markers are wiped, a stretch of precise work the learner has to find
    # by chance; with the demos in its batches the critic learns what wiping earns from the start
    Arm(
        "sac-model-object-support-absorbing-demos",
        "SAC, reward model (qrl on the object state, guarded by the demos), failures absorbing, demos in its batches",
        "sac",
        "model-object",
        seeds=1,
        support=True,
        form="absorbing",
        demos=True,
    ),
    Arm("sac-sparse", "SAC, sparse reward", "sac", "sparse"),
    Arm("sac-sparse-demos", "SAC, sparse reward, demos in its batches", "sac", "sparse", seeds=1, demos=True),
    # robosuite's dense reward pays up to 0.5 a step for reaching and turning the handle and 1 at a
    # success; with the episode ended at a success (this project's robosuite default) hovering by
    # the handle for the rest of the horizon earns more than opening the door, so this first arm
    # measured a task robosuite never set: its seed 0 collected 118 an episode by hovering and opened
    # the door twice in its 600-episode log (README). Kept as measured; the arm that counts is the next.
    Arm(
        "sac-dense",
        "SAC, robosuite's dense reward, episodes ended at a success",
        "sac",
        "dense",
        seeds=1,
        dense_ends_at_success=True,
    ),
    Arm("sac-dense-horizon", "SAC, robosuite's dense reward, episodes to the horizon (as robosuite's)", "sac", "dense"),
    Arm("ppo-model", "PPO (Table 3), reward model (qrl)", "ppo", "model"),
    Arm("ppo-sparse", "PPO (Table 3), sparse reward", "ppo", "sparse"),
    # the paper's loss, and its other baselines (issue 15), one seed each, in the recipe that opened
    # the door with qrl (the object state, guarded by the demos): only the representation differs
    *(
        Arm(
            f"sac-model-object-support-{method}",
            f"SAC, reward model ({label} on the object state, guarded by the demos)",
            "sac",
            f"model-object-{method}",
            seeds=1,
            support=True,
        )
        for method, label in (("tdrp", "the paper's loss"), ("mlr", "mlr"), ("dreamer", "dreamer"))
    ),
    # BiPaRS is a training mode on PPO: its given shaping f is that guarded qrl reward model's, and
    # the PPO arm with that reward model at a fixed weight (z = 1) is beside it
    Arm(
        "ppo-model-object-support",
        "PPO (Table 3), reward model (qrl on the object state, guarded by the demos)",
        "ppo",
        "model-object",
        seeds=1,
        support=True,
    ),
    # that arm and the sparse one ended at 0% with the policy's std still at 1.0 and its mean past the
    # action bounds in a quarter to a third of the demos' states' action dimensions, the failure
    # PPO's plain Gaussian had on the generated mazes (bench/LAYOUTS.md); squashed, as they are
    Arm(
        "ppo-model-object-support-squash",
        "PPO (Table 3, squashed), reward model (qrl on the object state, guarded by the demos)",
        "ppo",
        "model-object",
        seeds=1,
        support=True,
        squash=True,
    ),
    Arm(
        "ppo-bipars-object-support",
        "PPO (Table 3), BiPaRS on that reward model (a learned weight z_phi)",
        "ppo",
        "model-object",
        seeds=1,
        support=True,
        bipars="model",
    ),
)

# arms made for a task after Door, from what failed there (Lift's grasp, Wipe's early ends): Door
# never ran them, and its table does not list them
MADE_AFTER_DOOR = (
    "sac-model-object-grip-noisy-support",
    "sac-model-object-grip-noisy-support-steep",
    "sac-model-object-support-potential",
    "sac-model-object-support-absorbing",
    "sac-model-object-support-demos",
    "sac-model-object-support-demos-layernorm",
    "sac-model-object-support-absorbing-demos",
    "sac-sparse-demos",
)
# made after Door and run on Door too: with the demos in half of every batch the recipe took Lift
# to 96% where every reward model alone stayed at 1 to 3%, and Door's recipe alone missed its
# target on one seed of three (43% at 300k); the sparse reward with the same demos is the control
BACK_TO_DOOR = ("sac-model-object-support-demos", "sac-sparse-demos")
# each task's arms: Door every arm but those made after it (bar BACK_TO_DOOR), the others as
# ARMS_AFTER_DOOR says
TASK_ARMS = {
    "Door": tuple(a.key for a in ARMS if a.key not in MADE_AFTER_DOOR or a.key in BACK_TO_DOOR),
    **ARMS_AFTER_DOOR,
}


@dataclass(frozen=True)
class Scale:
    steps: int = 300_000
    demos: int = 100
    # the demos start from the robot's joints perturbed by this much (radians; robosuite's own
    # starts: 0.02): from robosuite's starts alone the Door encoder rated a state the demos never
    # visit (the gripper 37 cm below the handle) at 25% of the start's distance, a false minimum
    # SAC parked at for 200k steps; fitted on demos from perturbed starts, 82% (README)
    demo_noise: float = 0.3
    # random-action episodes from the first demos' own starts (same seeds: same object placement
    # and joints), for the play reward model; from other starts, qrl told play episodes from demos
    # by their start alone (the door's placement), as the maze's encoders did by the goal draw
    play_episodes: int = 60
    seeds: dict | None = None  # task -> seeds
    eval_episodes: int = 20
    checkpoint_every: int = 25_000
    max_steps: int | None = None  # None: the env's horizon (500)
    fit_epochs: int | None = None  # None: the method's default
    sac: LearnerPreset = SAC_ROBOSUITE
    ppo: LearnerPreset = PAPER

    def seeds_of(self, task: str, arm: Arm) -> int:
        if arm.key not in TASK_ARMS[task]:
            return 0
        return arm.seeds or (self.seeds or {"Door": 3}).get(task, 1)

    def steps_of(self, task: str) -> int:
        return self.steps // 2 if task in SMALLER else self.steps

    @classmethod
    def smoke(cls) -> Scale:
        return cls(
            steps=300,
            demos=2,
            demo_noise=0.05,  # two demos of 150 steps: from farther starts the expert may not finish
            play_episodes=2,
            seeds={"Door": 1, "Lift": 1},
            eval_episodes=1,
            checkpoint_every=150,
            max_steps=150,  # the Door expert needs about 140 steps
            fit_epochs=2,
            sac=SAC_ROBOSUITE.with_overrides(learning_starts=100, batch_size=16, buffer_size=2000, net_arch=(16,)),
            ppo=PAPER.with_overrides(num_envs=2, n_steps=32, batch_size=32, n_epochs=1, net_arch=(16,)),
        )


def env_of(task: str, scale: Scale, dense: bool = False, ends_at_success: bool = False) -> str:
    options = [f"max_steps={scale.max_steps}"] if scale.max_steps else []
    options += ["reward_shaping=True", f"terminate_on_success={str(ends_at_success).lower()}"] if dense else []
    return f"robosuite:{task}" + ("?" + "&".join(options) if options else "")


def demo_env(task: str, scale: Scale) -> str:
    """The env the demos (and the play) are recorded in: the task's, from perturbed starts."""
    return str(parse_env_spec(env_of(task, scale)).with_options(initialization_noise=str(scale.demo_noise)))


DEMO_SEED = 0
# every robot's own state in robosuite's flat observation (joints, gripper, end effector)
ROBOT_STATE = "robot?_proprio-state*"


def demos_of(root: Path, task: str, scale: Scale) -> Path:
    """The task's expert demos (recorded once, bench.lib.cache), from perturbed starts."""
    return collected(root, f"{task}-expert", demo_env(task, scale), "expert", scale.demos, seed=DEMO_SEED)


def play_of(root: Path, task: str, scale: Scale) -> Path:
    """Random actions from the first `play_episodes` demos' starts (the demos' seed: the same resets)."""
    return collected(root, f"{task}-play", demo_env(task, scale), "random", scale.play_episodes, seed=DEMO_SEED)


# Gaussian noise on the expert's actions (`collect --action-noise`, half-widths of the bounds) for
# the noisy demos: the expert is closed-loop, so each demo drifts off its path and comes back (as
# DART records them, Laskey et al. 2017), and the demos cover states beside the path and the way
# back from them. On Lift the expert still lifts the cube in 87 of 100 episodes; its demos' tube
# (reward/support.py) is 0.85 normalised units against the clean demos' 0.44 to 0.54
DEMO_ACTION_NOISE = 0.3


def noisy_demos_of(root: Path, task: str, scale: Scale) -> Path:
    """The task's expert demos with DEMO_ACTION_NOISE on every action, from the demos' starts."""
    env = demo_env(task, scale)
    return collected(
        root, f"{task}-expert-noisy", env, "expert", scale.demos, seed=DEMO_SEED, action_noise=DEMO_ACTION_NOISE
    )


class EncoderRecipe(NamedTuple):
    """How an arm's encoder is made: its cache name, the method, whether random play is fitted on
    beside the demos, the columns it ignores (`fit-encoder --ignore-columns` entries), and whether
    its demos are the noisy ones (then its goals and its guard's support are theirs too)."""

    name: str
    method: str
    with_play: bool
    ignored: tuple[str, ...]
    noisy: bool = False


def recipe_demos(root: Path, task: str, scale: Scale, recipe: EncoderRecipe) -> Path:
    """The demos a recipe's encoder is fitted on (beside play, if it has play), its goals and its guard come from."""
    return (noisy_demos_of if recipe.noisy else demos_of)(root, task, scale)


# the robot's own state but the gripper's opening (robot0_gripper_qpos: the fingers' joints)
BUT_GRIP = ("robot?_joint*", "robot?_eef*", "robot?_gripper_qvel")
# the encoder behind each reward-model arm
ENCODER_OF = {
    "model": EncoderRecipe("qrl", "qrl", False, ()),
    "model-play": EncoderRecipe("qrl-play", "qrl", True, ()),
    "model-object": EncoderRecipe("qrl-object", "qrl", False, (ROBOT_STATE,)),
    "model-object-grip": EncoderRecipe("qrl-object-grip", "qrl", False, BUT_GRIP),
    "model-object-grip-noisy": EncoderRecipe("qrl-object-grip-noisy", "qrl", False, BUT_GRIP, noisy=True),
    **{f"model-object-{m}": EncoderRecipe(f"{m}-object", m, False, (ROBOT_STATE,)) for m in ("tdrp", "mlr", "dreamer")},
}


def reward_models(root: Path, task: str, scale: Scale, arms: list[Arm]) -> dict[str, RewardModel]:
    """The task's reward models that `arms` use, by encoder method, made as `fit-encoder`, `goals`,
    `shape` make them: lambda from Table 2 on the tasks of `TABLE_2_HERE`, else the maze's rule,
    lambda * d(s_0) = 0.5."""
    encoders = sorted({ENCODER_OF[a.reward] for a in arms if a.reward in ENCODER_OF and scale.seeds_of(task, a)})
    if not encoders:
        return {}
    models = {}
    for recipe in encoders:
        name, method, with_play, ignored, _ = recipe
        data = load_dataset(recipe_demos(root, task, scale, recipe))
        fitted_on = load_dataset([demos_of(root, task, scale), play_of(root, task, scale)]) if with_play else data
        # the cache keys the columns' names, as they were keyed before entries could name observables
        names = list(data.meta.obs_names)
        columns = tuple(names[i] for i in named_columns(data, FitConfig(ignore_columns=ignored)))
        config = FitConfig(method=method, step=25, epochs=scale.fit_epochs, ignore_columns=columns)
        encoder, _ = fitted(root, f"{task}-{name}", fitted_on, config)
        goals = make_goals(encoder, data)  # the demos' successes and starts, as `tdrp goals demos.mcap`
        preset = task if task in TABLE_2_HERE else None
        lam = None if preset else start_scaled_lambda(goals.start_distance)
        models[name] = RewardModel.from_goals(encoder, goals, lam, preset, env_spec=env_of(task, scale), step=25)
        for arm in arms:
            if ENCODER_OF.get(arm.reward) == recipe and model_key(arm) not in models:
                models[model_key(arm)] = arm_variant(models[name], goals.start_distance, data, arm)
    return models


def arm_variant(model: RewardModel, start_distance: float, demos: Dataset, arm: Arm) -> RewardModel:
    """The task's reward model as `arm` shapes it: lambda rescaled where the arm sets lambda * d(s_0)
    (as `shape --lambda`), in its form (as `shape --form`), guarded by the demos where it asks (as
    `shape --support demos.mcap`)."""
    if arm.start_shaping is not None:
        model = replace(model, lam=start_scaled_lambda(start_distance, arm.start_shaping))
    if arm.form != model.form:
        model = replace(model, form=arm.form)
    return guarded(model, demos) if arm.support else model


def run_config(task: str, arm: Arm, seed: int, scale: Scale, root: Path | None = None) -> dict:
    learner = scale.sac if arm.algo == "sac" else scale.ppo
    if arm.squash:
        learner = learner.with_overrides(**SQUASHED_NARROW)
    if arm.critic_layer_norm:
        learner = learner.with_overrides(critic_layer_norm=True)
    online = {}
    if arm.online:  # qrl, as offline, on the demos beside the policy's episodes
        online = {"online": True, "online_options": {"method": "qrl", "data": [str(demos_of(root, task, scale))]}}
    shaping = {"shaping": "bipars", "bipars_options": {"f": arm.bipars}} if arm.bipars else {}
    demos = {"demos": (demos_of(root, task, scale),)} if arm.demos else {}
    return {
        **online,
        **shaping,
        **demos,
        "env": env_of(task, scale, dense=arm.reward == "dense", ends_at_success=arm.dense_ends_at_success),
        "learner": learner,
        "preset": "robosuite" if arm.algo == "sac" else "paper",
        "timesteps": scale.steps_of(task),
        "seed": seed,
        "checkpoint_every": scale.checkpoint_every,
        "vec_env": "dummy",  # one process: the other core is someone else's
    }


def model_key(arm: Arm) -> str:
    """An arm's reward model's key in reward_models' result: its encoder's name, then whether it is
    guarded, at what lambda * d(s_0) and in what form, where not the task's."""
    key = ENCODER_OF[arm.reward].name + ("+support" if arm.support else "")
    key += f"@{arm.start_shaping:g}" if arm.start_shaping is not None else ""
    return key + (f"~{arm.form}" if arm.form != "paper" else "")


def arm_reward(models: dict[str, RewardModel], arm: Arm) -> RewardModel | None:
    if arm.reward not in ENCODER_OF:
        return None
    return models.get(model_key(arm))


def runs_part(
    root: Path, tasks: list[str], arms: list[Arm], scale: Scale, results: Path, seeds: set[int] | None = None
) -> None:
    """Every run, seed-major (seed 0 of every arm first), the SAC arms of Door before anything; each
    finished run goes into the run record beside `results` at once (`_started`). With `seeds`, only
    those (another process may be running the others: two never share a run)."""
    for task in tasks:
        models = reward_models(root, task, scale, arms)
        most = max(scale.seeds_of(task, arm) for arm in arms)
        for seed in range(most):
            for arm in arms:
                if seed < scale.seeds_of(task, arm) and (seeds is None or seed in seeds):
                    started = time.perf_counter()
                    run = trained(
                        root,
                        _prefix(task, arm, seed),
                        arm_reward(models, arm),
                        **run_config(task, arm, seed, scale, root),
                    )
                    print(
                        f"{task} {arm.key} seed {seed}: {run.path.name} ({time.perf_counter() - started:.0f} s)",
                        flush=True,
                    )
                    record = read_run_record(results)
                    _started(root, task, arm, seed, scale, models, record)  # evaluates it, and records it
                    write_run_record(results, record)


def evaluations(root: Path, task: str, run: RunDir, scale: Scale) -> dict:
    """Deterministic success of the best and the final policy of a finished run (cached beside it)."""
    path = run.path / "bench-evaluation.json"
    if path.exists():
        return json.loads(path.read_text())
    env = env_of(task, scale)  # judged on the task's own (sparse) success
    result = {}
    for name, policy in (("final", run.policy), ("best", run.best_policy)):
        if policy.exists():
            result[name] = evaluate_policy(env, policy, scale.eval_episodes).success_rate
    path.write_text(json.dumps(result) + "\n")
    return result


@dataclass(frozen=True)
class _Started:
    """A run `runs_part` makes of an arm and seed, as far as it got: its curve, its summary once it
    has finished (None while it is under way, interrupted to be resumed), and then its evaluation;
    `recorded` when it comes from the run record (the cache has lost it)."""

    name: str
    curve: dict
    summary: dict | None
    evaluation: dict | None
    speed: dict | None = None  # run_speed's
    recorded: bool = False
    renamed: bool = False  # recorded under another name of the same arm and seed (`_recorded_as`)
    weights: dict | None = None  # a BiPaRS run's z_phi at its last update (final_weights)

    @property
    def reached(self) -> float:
        """The env steps it has reached; infinite once finished (it reached all it will)."""
        return float("inf") if self.summary is not None else float(self.curve["timesteps"][-1])

    def to_record(self) -> dict:
        curve = {k: [float(v) for v in values] for k, values in self.curve.items()}
        entry = {"curve": curve, "summary": self.summary, "evaluation": self.evaluation, "speed": self.speed}
        return entry | ({"weights": self.weights} if self.weights else {})

    @classmethod
    def from_record(cls, name: str, entry: dict, renamed: bool = False) -> _Started:
        curve = {k: np.asarray(v, dtype=float) for k, v in entry["curve"].items()}
        figures = entry["summary"], entry["evaluation"], entry.get("speed")
        return cls(name, curve, *figures, recorded=True, renamed=renamed, weights=entry.get("weights"))


def run_speed(run: RunDir) -> dict | None:
    """Env steps/s and gradient updates/s of a run's latest stretch (since it was last started or
    resumed), from SB3's progress.csv: its `time/` figures restart with every `learn`, so a
    resumed run's summary seconds cover only the stretch since its resume. Measured from the first
    row that has trained (SAC's first `learning_starts` steps are random actions and no updates,
    several times faster). None before SB3 has logged twice."""
    if not run.progress.is_file():
        return None
    with run.progress.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("time/time_elapsed")]
    trained = [r for r in rows if float(r.get("train/n_updates") or 0) > 0]
    rows = trained if len(trained) >= 2 else rows
    if len(rows) < 2:
        return None
    first, last = rows[0], rows[-1]
    seconds = float(last["time/time_elapsed"]) - float(first["time/time_elapsed"])
    if seconds <= 0:
        return None
    steps = float(last["time/total_timesteps"]) - float(first["time/total_timesteps"])
    updates = [float(r["train/n_updates"]) for r in (first, last) if r.get("train/n_updates")]
    return {
        "env_steps_per_s": steps / seconds,
        "updates_per_s": (updates[-1] - updates[0]) / seconds if len(updates) == 2 else None,
    }


def run_record_path(results: Path) -> Path:
    """The curve, summary and evaluation of every run the report has seen, kept beside the report
    (bench.lib.cache.kept_beside): a run's cache entry (policies, replay buffer) is gigabytes."""
    return kept_beside(results, "robosuite-runs.json")


def read_run_record(results: Path) -> dict:
    return read_json(run_record_path(results))


def read_json(path: Path) -> dict:
    """A record kept beside the report (kept_beside), or {} before the first."""
    return json.loads(path.read_text()) if path.is_file() else {}


def write_json(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomically(path, json.dumps(record, sort_keys=True) + "\n")


def write_run_record(results: Path, record: dict) -> None:
    """The record, each run's summary with its files named as in its run directory: the record is
    committed beside the report, and the cache's absolute paths are this machine's alone."""
    for entry in record.values():
        if entry.get("summary"):
            entry["summary"] = {k: _in_run_dir(v) for k, v in entry["summary"].items()}
    write_json(run_record_path(results), record)


def _in_run_dir(value):
    """An absolute path's name (a run's policy, best policy, checkpoint, its directory); else the value."""
    return Path(value).name if isinstance(value, str) and Path(value).is_absolute() else value


def _started(root: Path, task: str, arm: Arm, seed: int, scale: Scale, models: dict, record: dict) -> _Started | None:
    """The run of this arm and seed if it has begun (it has a curve), or None; nothing is trained.
    A run the cache lacks is taken from `record` (the same run name: the same config and reward);
    a run the cache has goes into `record`, unless the record's reached further (a run restarted
    after its cache was lost does not erase what the lost one measured)."""
    model = arm_reward(models, arm)
    if model is None and arm.reward in ENCODER_OF:  # not built: the cache has no run of this arm
        return _recorded_as(record, _prefix(task, arm, seed), renamed=False)
    config = run_config(task, arm, seed, scale, root)
    run, _ = run_entry(root, _prefix(task, arm, seed), model, **config)
    name = run.path.name
    summary = json.loads(run.summary.read_text()) if run.summary.is_file() else {"interrupted": True}
    finished = None if summary.get("interrupted", False) else summary
    curve = run.read_curve() if run.curve.is_file() else None
    if finished is None and (curve is None or not len(curve["timesteps"])):
        if name in record:
            return _Started.from_record(name, record[name])
        return _recorded_as(record, _prefix(task, arm, seed))
    evaluation = evaluations(root, task, run, scale) if finished is not None else None
    weights = final_weights(run.progress) if arm.bipars and run.progress.is_file() else None
    started = _Started(name, curve, finished, evaluation, run_speed(run), weights=weights)
    if name not in record or _Started.from_record(name, record[name]).reached <= started.reached:
        record[name] = started.to_record()
    return started


def _prefix(task: str, arm: Arm, seed: int) -> str:
    return f"{task}-{arm.key}-seed{seed}"


def _named(prefix: str, name: str) -> bool:
    """Whether `name` is a run of `prefix` (its arm and seed), whatever its digest."""
    return name.startswith(prefix + "-") and "-" not in name[len(prefix) + 1 :]


def _recorded_as(record: dict, prefix: str, renamed: bool = True) -> _Started | None:
    """The furthest run the record has of this arm and seed under another name, or None. A run's
    name digests its reward model, and a reward model its demos and its fit's config: demos
    recorded on another CPU differ in their last bits (MuJoCo is not bit-identical across CPUs),
    and a config field added later changes the digest, so the same recipe gets another name, and a
    run measured under the old one would drop out of the report. Not `renamed` where the current
    name is unknown (its reward model was not built)."""
    found = [_Started.from_record(n, e, renamed=renamed) for n, e in record.items() if _named(prefix, n)]
    return max(found, key=lambda r: r.reached, default=None)


def has_begun(root: Path, task: str, arm: Arm, scale: Scale, record: dict) -> bool:
    """Whether any seed of `arm` has a run in the cache or the run record, under any name."""
    return in_cache(root, task, arm, scale) or _has_run(list(record), task, arm, scale)


def in_cache(root: Path, task: str, arm: Arm, scale: Scale) -> bool:
    """Whether any seed of `arm` has a run in the cache, under any name: the report builds the
    reward models of those arms alone, and takes the others from the run record (an encoder no
    cached run uses costs minutes to hours to fit, on data it may first have to collect)."""
    return _has_run([p.name for p in (root / "runs").glob(f"{task}-{arm.key}-seed*")], task, arm, scale)


def _has_run(names: list[str], task: str, arm: Arm, scale: Scale) -> bool:
    prefixes = [_prefix(task, arm, s) for s in range(scale.seeds_of(task, arm))]
    return any(_named(p, n) for p in prefixes for n in names)


# the training success levels whose first env step the report gives: any success, half, the target
LEVELS = (0, 0.5, 0.8)


def first_at(curve: dict, level: float) -> float:
    """Env steps at which the training success first reaches `level` (> 0: any success)."""
    hit = np.flatnonzero(curve["success_rate"] >= level) if level > 0 else np.flatnonzero(curve["success_rate"] > 0)
    return float(curve["timesteps"][hit[0]]) if len(hit) else float("nan")


def _steps(values: list[float], reached: list[float]) -> str:
    """Env steps of each seed (first_at), "never" for a finished run that never got there and
    "not by Nk" for one still under way."""
    return " / ".join(
        (f"{v / 1000:.0f}k" if not np.isnan(v) else "never" if r == float("inf") else f"not by {r / 1000:.0f}k")
        for v, r in zip(values, reached, strict=True)
    )


def _rates_at(curves: list[dict], reached: list[float], mark: int) -> str:
    """Success at `mark` env steps: the mean and each seed's once every seed has reached it; before
    that each seed's that has, and for the others their last figure and where (no mean: it would
    mix the two)."""
    if min(reached) >= mark:
        return seeds_cell([at(c, mark) for c in curves])
    if max(reached) < mark:
        return "not reached yet"
    return " / ".join(
        f"{at(c, mark):.0%}" if r >= mark else f"{c['success_rate'][-1]:.0%} at {r / 1000:.0f}k"
        for c, r in zip(curves, reached, strict=True)
    )


def report_marks(steps: int) -> list[int]:
    """The env steps the table reports success at: the issue's 100k, 200k, 300k within the budget,
    and the budget's end (the smaller tasks' 150k) where it is none of them."""
    return sorted({m for m in (100_000, 200_000, 300_000) if m <= steps} | {steps})


def task_rows(
    root: Path, task: str, arms: list[Arm], begun: list[Arm], scale: Scale, models: dict, record: dict
) -> tuple[list[str], list[tuple[str, list]]]:
    """The report's table rows of one task, and the curves of each arm for its figure (`_started`
    reads and fills the run record); the arms not `begun` are rows of "not run yet"."""
    steps = scale.steps_of(task)
    marks = report_marks(steps)
    levels = [f"to {level:.0%}" if level else "first success" for level in LEVELS]
    head = [task, *(f"@{m / 1000:g}k" for m in marks), *levels, "eval best", "eval final", "env steps/s / updates/s"]
    lines, curves, weighted = [], [], []
    for arm in (a for a in arms if scale.seeds_of(task, a)):
        seeds = range(scale.seeds_of(task, arm)) if arm in begun else []
        runs = [(s, _started(root, task, arm, s, scale, models, record)) for s in seeds]
        renamed = [s for s, r in runs if r is not None and r.renamed]
        runs = [r for _, r in runs if r is not None]
        if not runs:
            lines.append(table_row([arm.label, *["not run yet"] * (len(head) - 1)]))
            continue
        # a run still under way (interrupted, to be resumed) shows what it has reached, and no more
        data, reached = [r.curve for r in runs], [r.reached for r in runs]
        evals = [r.evaluation for r in runs if r.summary is not None]
        speed = [r.speed["env_steps_per_s"] for r in runs if r.speed]
        # SAC's gradient steps per second (PPO's updates are not per env step)
        updates = [r.speed["updates_per_s"] for r in runs if r.speed and r.speed["updates_per_s"] is not None]
        cells = [_rates_at(data, reached, m) for m in marks]
        cells += [_steps([first_at(c, level) for c in data], reached) for level in LEVELS]
        # evaluated once a run has finished: while others are under way, say whose figure it is
        finished = "" if len(evals) == len(runs) else f", {len(evals)} finished of {len(runs)}"
        cells += (
            [seeds_cell([e.get(k, 0.0) for e in evals]) + finished for k in ("best", "final")]
            if evals
            else ["after the run", "after the run"]
        )
        cells.append(
            (f"{np.mean(speed):.0f}" + (f" / {np.mean(updates):.0f}" if arm.algo == "sac" and updates else ""))
            if speed
            else "-"
        )
        # a cached run short of its budget resumes; a recorded one stopped there for good
        short = [(r.recorded, f"{r.reached / 1000:.0f}k") for r in runs if r.reached != float("inf")]
        under_way, stopped = [k for lost, k in short if not lost], [k for lost, k in short if lost]
        count = f"{len(runs)} seed{'s' if len(runs) > 1 else ''}"
        status = f"; under way, at {', '.join(under_way)}" if under_way else ""
        lost = sum(r.recorded for r in runs)
        status += f"; {lost} from the run record, {'its' if lost == 1 else 'their'} cache lost" if lost else ""
        status += f", stopped at {', '.join(stopped)}" if stopped else ""
        if renamed:
            which = ", ".join(map(str, renamed))
            status += f", seed{'s' if len(renamed) > 1 else ''} {which} under an earlier name"
        lines.append(table_row([f"{arm.label} ({count}{status})", *cells]))
        curves.append((arm.label, data))
        if any(r.weights for r in runs):
            weighted.append(f"{arm.label}: {weights_cell([r.weights for r in runs if r.weights])}")
    table = [*table_head(head), *lines]
    if weighted:
        table += [
            "",
            "BiPaRS's learned weight z_phi (starting at 1: the given shaping as it is) at its last update, mean and "
            "spread over that rollout's states, per seed: " + "; ".join(weighted) + ".",
        ]
    return table, curves


def figure(task: str, curves: list, scale: Scale, path: Path) -> None:
    """Each seed's curve, thin, to where it has reached (a dot where a run stopped short of the
    budget), and each arm's mean over its seeds, thick, only where every seed has reached: a mean
    over the seeds still running would fall when a seed stopped at 100% leaves it."""
    fig, ax = plt.subplots(figsize=(7, 4.2 + 0.16 * len(curves)))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    steps = scale.steps_of(task)
    for k, (label, data) in enumerate(curves):
        colour = colours[k % len(colours)]
        for curve in data:
            ax.plot(curve["timesteps"], curve["success_rate"], color=colour, lw=0.8, alpha=0.55)
            if curve["timesteps"][-1] < steps:
                ax.plot(curve["timesteps"][-1], curve["success_rate"][-1], "o", color=colour, ms=3)
        grid, ys = on_grid(data, steps)
        shared = grid <= min(c["timesteps"][-1] for c in data)
        ax.plot(grid[shared], ys[:, shared].mean(0), color=colour, lw=2, label=f"{label} ({len(data)})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (last 100 training episodes)")
    ax.set_title(
        f"robosuite {task}: sparse reward, reward model, hand-written dense reward\n(thin: each seed, a dot where "
        "it stopped; thick: the mean, where every seed has reached)",
        fontsize=10,
    )
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13))  # below: the curves fill the axes
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


STALL_EPISODES = 3  # deterministic episodes of each reward-model arm's policy in the stall figure
# what a task's stall lines read of its progress: Wipe's `proportion_wiped`, the first of its
# condensed object observables (its success: every marker wiped)
TASK_PROGRESS = {"Wipe": TaskProgress("object-state[0]", "of the markers wiped")}


def stall_policy(run: RunDir) -> tuple[Path, str, int] | None:
    """The policy a stall figure rolls out, what it is, and the env steps behind it: the final one
    once the run has one, else its newest checkpoint (a run under way)."""
    if run.policy.is_file() and run.summary.is_file():
        return run.policy, "final", int(json.loads(run.summary.read_text())["timesteps"])
    latest = run.latest_checkpoint()
    if latest is None:
        return None
    steps = RunDir.checkpoint_steps(latest) or 0
    return latest, f"at {steps / 1000:.0f}k", steps


def stalls(root: Path, task: str, arms: list[Arm], scale: Scale, models: dict, record: dict) -> list[Stall]:
    """The seed of every reward-model arm whose cached policy has trained longest (the lower seed
    of a tie; a seed begun minutes ago says nothing of where the arm stalls), rolled out (cached)
    and seen by its reward model (an online arm's newest one), after the demos; [] when no such
    arm has one. `record` (the stall record's entry of `task`) keeps each arm's stall and gives it
    back where the cache has none, or only a policy trained for fewer env steps (a run restarted
    on a machine whose cache began empty)."""
    found, fresh_model, first_demos = [], None, None
    for arm in (a for a in arms if a.reward in ENCODER_OF):
        model, candidates = arm_reward(models, arm), []
        for seed in range(scale.seeds_of(task, arm) if model is not None else 0):
            run, _ = run_entry(root, _prefix(task, arm, seed), model, **run_config(task, arm, seed, scale, root))
            policy = stall_policy(run) if run.path.is_dir() else None
            if policy is not None:
                candidates.append((seed, run, policy))
        kept = record.get(arm.key)
        if not candidates or (kept is not None and kept["steps"] > max(c[2][2] for c in candidates)):
            if kept is not None:
                found.append(Stall.from_record(kept))
            continue
        seed, run, policy = max(candidates, key=lambda c: (c[2][2], -c[0]))  # most steps, then lowest seed
        if arm.online and run.online_reward.is_file():
            model = RewardModel.load(run.online_reward)
        episodes = collected(root, f"{task}-stall-{arm.key}", env_of(task, scale), str(policy[0]), STALL_EPISODES)
        demos = load_dataset(recipe_demos(root, task, scale, ENCODER_OF[arm.reward]))
        label = f"{arm.label}, seed {seed}, {policy[1]}"
        stall = stall_of(label, model, demos, load_dataset(episodes), TASK_PROGRESS.get(task))
        record[arm.key] = {"steps": policy[2], **stall.to_record()}
        found.append(stall)
        if fresh_model is None:
            fresh_model, first_demos = model, demos
    if not found:
        return []
    if fresh_model is not None:  # the figure's grey lines: the demos under the first reward model this cache has
        record[DEMOS_STALL] = {"steps": 0, **demos_stall(fresh_model, first_demos, STALL_EPISODES).to_record()}
    return [Stall.from_record(record[DEMOS_STALL]), *found]


DEMOS_STALL = "demos"  # the stall record's entry of the demos' own states, beside the arms' keys


def stall_record_path(results: Path) -> Path:
    """Each task's stall lines as arrays, kept beside the report as the run record is: the
    policies they roll out live in the cache, and the report's stall lines and figure would
    leave with it."""
    return kept_beside(results, "robosuite-stalls.json")


def stall_lines(found: list[Stall], task: str) -> list[str]:
    """One line per policy: where its episodes end in its model's distance and how far off the demos."""
    lines = [
        f"Where the policies stall ({STALL_EPISODES} deterministic episodes each; a failure's distances are "
        "medians over its second half, a success's learned distance is the one at the success; the distance to "
        "the nearest state of the demos its encoder was fitted on is in that encoder's normalised units, beside "
        "the demos' own: a demo's second half against the other demos, under the same encoder)."
    ]
    for stall in found[1:]:
        lines.append(f"- {stall.label}: {stall_summary(stall, TASK_PROGRESS.get(task))}.")
    return lines


def _ends_and_progress(stall: Stall, progress: TaskProgress | None) -> str:
    """How the episodes that did not succeed ended (with their median length), and the task's
    progress at their ends, where the record has them."""
    text, ended = "", []
    if stall.ends is not None:
        lengths = stall.lengths()
        for end, how in (("failure", "at a failure"), ("time limit", "by the time limit")):
            chosen = [n for n, e in zip(lengths, stall.ends, strict=True) if e == end]
            if chosen:
                ended.append(
                    f"{len(chosen)} {'ended ' if not ended else ''}{how} (median {np.median(chosen):.0f} steps)"
                )
        text = f"; {', '.join(ended)}" if ended else ""
    if stall.progress is not None and progress is not None:
        text += f"; {np.median(stall.progress):.0%} {progress.what} (median at the episodes' ends)"
    return text


def stall_summary(stall: Stall, progress: TaskProgress | None = None) -> str:
    """How many succeed, where the failures stall (distance and off the demos), how low the
    distance is at the successes (a success ends its episode, so its last half is not a stall), how
    the others ended and the task's progress at the ends, where the stall has them."""
    text = f"{sum(stall.success)} of {len(stall.success)} succeed"
    failed = stall.end_fraction(succeeded=False)
    if failed is not None:
        who = "the failures'" if any(stall.success) else "the"
        text += (
            f"; {who} learned distance ends at {failed:.0%} of the start's, "
            f"{stall.end_off_demos(succeeded=False):.2f} from the nearest demo state{_beside_demos(stall)}"
        )
    at_success = stall.success_fraction()
    if at_success is not None:
        text += f"; at a success it is {at_success:.0%} of the start's"
        if failed is None:
            text += (
                f", the episodes' last halves {stall.end_off_demos(succeeded=True):.2f} from the nearest demo "
                f"state{_beside_demos(stall)}"
            )
    return text + _ends_and_progress(stall, progress)


def _beside_demos(stall: Stall) -> str:
    return "" if stall.demos_off is None else f" (the demos' own: {stall.demos_off:.2f})"


def report(root: Path, tasks: list[str], arms: list[Arm], scale: Scale, out: Path, command: str) -> None:
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = [
        "# robosuite: the reward model against the sparse and the hand-written reward",
        "",
        f"Written by `{command}` on {stamp}, on {platform.machine()} with 2 cores and no GPU, from the runs "
        "in the cache (a run still under way is marked, with the env steps it has reached), and from the run "
        f"record (`results/{run_record_path(out).name}`: the figures of every run reported, kept for a run "
        "whose cache is lost). Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + ".",
        "",
        f"Protocol: {scale.demos} scripted-expert demonstrations per task (`collect --policy expert`) from perturbed "
        f"starts (`initialization_noise={scale.demo_noise}`: the robot's initial joints, in radians), the default "
        "encoder (qrl, step 25) fitted on them, its goal set, lambda from the paper's Table 2 (Door 0.05) or else "
        "lambda * d(s_0) = 0.5; SAC preset `robosuite` (robosuite's benchmark: batch 128, 1 gradient step per env "
        "step, 256-256), PPO preset `paper` (Table 3, 8 envs); horizon 500; success over the last 100 training "
        f"episodes; evaluation: {scale.eval_episodes} deterministic episodes of the best and of the final policy; "
        f"each seed's figure in brackets. Play: {scale.play_episodes} random-action episodes from the first demos' "
        "own starts (the demos' seed, so the same object placements and joints). A seed \"under an earlier "
        'name" comes from the run record under another cache key of the same arm and seed: its reward model '
        "fitted on demos recorded on another machine (MuJoCo is not bit-identical across CPUs) or by an older "
        "version of the fit's config, or its env spelt otherwise (the dense arm's `terminate_on_success=true`, "
        "said since it stopped being the dense reward's default). Its figures are the record's; \"its cache "
        'lost" means the cache has no run under the current name.',
        "",
        "Episodes end at a success with the sparse reward and the reward models, and run to the horizon with "
        "robosuite's dense reward, as robosuite's own episodes do: ended at a success, that reward pays more "
        "for hovering by the goal than for reaching it (README).",
        "",
    ]
    record = read_run_record(out)
    for task in tasks:
        begun = [a for a in arms if has_begun(root, task, a, scale, record)]
        # once: the table and the stalls both ask; only for runs in the cache, the rest is recorded
        models = reward_models(root, task, scale, [a for a in begun if in_cache(root, task, a, scale)])
        table, curves = task_rows(root, task, arms, begun, scale, models, record)
        write_run_record(out, record)
        png = out.parent / "results" / f"robosuite-{task.lower()}.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        if curves:
            figure(task, curves, scale, png)
            text += [*table, "", f"![{task}](results/{png.name})", ""]
        else:
            text += [*table, ""]
        kept = read_json(stall_record_path(out))
        found = stalls(root, task, begun, scale, models, kept.setdefault(task, {}))
        write_json(stall_record_path(out), kept)
        if found:
            picture = png.with_name(f"robosuite-{task.lower()}-stall.png")
            stall_figure(f"robosuite {task}: the reward model's distance along the policies' episodes", found, picture)
            text += [*stall_lines(found, task), "", f"![{task} stalls](results/{picture.name})", ""]
        elif any(a.reward in ENCODER_OF for a in begun):
            text += [
                "Where the policies stall: no reward-model policy of this task is in the cache, and the stall "
                f"record (`results/{stall_record_path(out).name}`) holds none of them.",
                "",
            ]
    out.write_text("\n".join(text) + "\n")
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.bench_robosuite",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--parts", default="runs,report", help="runs, report, or both.")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--arms", default=",".join(a.key for a in ARMS), help="Comma-separated arm keys.")
    parser.add_argument("--steps", type=int, default=None, help="Env steps per run.")
    parser.add_argument("--seeds", default=None, help="Only these seeds, comma-separated (default: every one).")
    parser.add_argument("--out", type=Path, default=cache_root() / "robosuite", help="Cache (bench.lib.cache).")
    parser.add_argument("--results", type=Path, default=BENCH / "ROBOSUITE.md")
    parser.add_argument("--smoke", action="store_true", help="Everything tiny: checks the code paths, not the method.")
    args = parser.parse_args()
    scale = Scale.smoke() if args.smoke else Scale()
    if args.steps:
        scale = replace(scale, steps=args.steps)
    known = {a.key: a for a in ARMS}
    unknown = set(args.arms.split(",")) - set(known)
    if unknown:
        parser.error(f"unknown arms {', '.join(sorted(unknown))}; expected {', '.join(known)}")
    arms = [known[k] for k in args.arms.split(",")]
    tasks = args.tasks.split(",")
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python -m bench.bench_robosuite " + shlex.join(sys.argv[1:])
    parts = set(args.parts.split(","))
    if "runs" in parts:
        seeds = {int(s) for s in args.seeds.split(",")} if args.seeds else None
        runs_part(args.out, tasks, arms, scale, args.results, seeds)
    if "report" in parts:
        report(args.out, tasks, [known[a.key] for a in ARMS], scale, args.results, command.strip())


if __name__ == "__main__":
    main()
