"""robosuite throughput on one core: where a control step's time goes, measured side by side.

Per task, with random actions (the same seeded episodes in every column):

1. env steps/s of the bare rollout loop (`tdrp_cli.rollout`, unlogged) and of `tdrp collect`
   recording the same episodes to MCAP (the logging overhead);
2. MuJoCo's physics alone for the same substeps (`mj_step` x control_timestep / model_timestep per
   control step): the limit no robosuite setting can pass;
3. settings that might make a step cheaper, each against robosuite's defaults, and each to be kept
   only if the episodes stay bit-identical (observations, rewards, success):
   - `lite_physics` off (robosuite 1.5 turns it on by default: mj_step1/mj_step2 around the
     controller instead of mj_forward + mj_step);
   - observables updated once per control step instead of at every substep (robosuite's loop
     calls every observable's update 25 times a step; with no delay, filter or corruption each
     samples once anyway): `tdrp_cli.envs.robosuite_env.update_observables_once_per_step`, which
     tdrp's robosuite envs use; the other columns run robosuite's own loop.

Interleaved rounds (best of `--rounds`), so drift in the machine's load hits every column alike.
Runs in `make bench`; `--smoke` checks the code paths on one short episode of Door.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tdrp_cli.collect import CollectConfig, collect
from tdrp_cli.envs import make_env
from tdrp_cli.rollout import RandomPolicy, episode_seed, rollout

TASKS = ("Door", "Lift", "NutAssemblySquare", "Wipe", "TwoArmPegInHole")


def spec_of(task: str, steps: int, **options) -> str:
    extra = "".join(f"&{k}={v}" for k, v in options.items())
    return f"robosuite:{task}?max_steps={steps}{extra}"


def robosuite_of(env):
    """The robosuite environment under tdrp's gym face."""
    return env.get_wrapper_attr("robosuite_env")


def robosuite_loop(env) -> None:
    """Give one env back robosuite's own observable loop (an update at every substep), undoing
    `update_observables_once_per_step`, which `make_env` installs."""
    del robosuite_of(env)._update_observables  # the instance's patch; the class's method remains


def episodes_of(spec: str, episodes: int, patch: Callable | None = None) -> tuple[float, float, list]:
    """(seconds to build the env, seconds of stepping, records) of `episodes` seeded random-action
    episodes, unlogged."""
    start = time.perf_counter()
    env = make_env(spec)
    if patch is not None:
        patch(env)
    policy = RandomPolicy(env)
    built = time.perf_counter()
    records = [rollout(env, policy, e, episode_seed(0, e)) for e in range(episodes)]
    stepped = time.perf_counter()
    env.close()
    return built - start, stepped - built, records


def identical(a: list, b: list) -> bool:
    fields = ("obs", "actions", "rewards", "success", "terminated", "truncated", "final_obs")
    return len(a) == len(b) and all(
        np.array_equal(getattr(x, f), getattr(y, f)) for x, y in zip(a, b, strict=True) for f in fields
    )


def physics_alone(spec: str, steps: int) -> float:
    """Control steps/s of MuJoCo's mj_step alone, substeps per control step as the task has them."""
    import mujoco

    env = make_env(spec)
    env.reset(seed=0)
    suite = robosuite_of(env)
    model, data = suite.sim.model._model, suite.sim.data._data
    substeps = round(suite.control_timestep / suite.model_timestep)
    start = time.perf_counter()
    for _ in range(steps * substeps):
        mujoco.mj_step(model, data)
    seconds = time.perf_counter() - start
    env.close()
    return steps / seconds


def bench_task(task: str, episode_steps: int, episodes: int, rounds: int, tmp: Path) -> None:
    spec = spec_of(task, episode_steps)
    base, tdrp = "robosuite's defaults", "observables once per step"
    variants = {
        base: lambda: episodes_of(spec, episodes, robosuite_loop),
        "lite_physics off": lambda: episodes_of(
            spec_of(task, episode_steps, lite_physics=False), episodes, robosuite_loop
        ),
        tdrp: lambda: episodes_of(spec, episodes),  # what tdrp's envs run
    }
    out = tmp / f"{task}.mcap"
    stepping: dict[str, float] = {}
    records: dict[str, list] = {}
    unlogged, logged = float("inf"), float("inf")  # env build and episodes, as `collect` does both
    episodes_of(spec, 1)  # warm-up: imports and first-build costs belong to no column
    for _ in range(rounds):
        for name, run in variants.items():
            built, seconds, records[name] = run()
            stepping[name] = min(stepping.get(name, float("inf")), seconds)
            if name == tdrp:  # what `collect` steps
                unlogged = min(unlogged, built + seconds)
        start = time.perf_counter()
        summary = collect(CollectConfig(spec, out, policy="random", episodes=episodes, seed=0, force=True))
        logged = min(logged, time.perf_counter() - start)
    steps = sum(r.length for r in records[base])
    assert summary.steps == steps
    limit = physics_alone(spec, steps)
    print(f"{task}: {episodes} random episodes of {episode_steps} steps ({steps:,} control steps), best of {rounds}")
    print(
        f"  MuJoCo mj_step alone          {limit:8.0f} steps/s   "
        f"(the limit: {stepping[base] * limit / steps:.1f}x robosuite's step)"
    )
    for name in variants:
        rate, change = steps / stepping[name], 100 * (stepping[name] / stepping[base] - 1)
        same = identical(records[name], records[base])
        verdict = "" if name == base else "  bit-identical" if same else "  episodes DIFFER: not kept"
        print(f"  env, {name:<25}{rate:8.1f} steps/s   {change:+6.1f}% time{verdict}")
    print(
        f"  tdrp collect (env built, episodes logged) {logged:6.2f} s against {unlogged:6.2f} s unlogged: "
        f"overhead {100 * (logged / unlogged - 1):+.1f}%"
    )


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_robosuite_speed", description=__doc__)
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--steps", type=int, default=100, help="Control steps per episode.")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--smoke", action="store_true", help="One short episode of Door, one round.")
    args = parser.parse_args()
    if args.smoke:
        args.tasks, args.steps, args.episodes, args.rounds = "Door", 10, 1, 1
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks.split(","):
            bench_task(task, args.steps, args.episodes, args.rounds, Path(tmp))


if __name__ == "__main__":
    main()
