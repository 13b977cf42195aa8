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
     samples once anyway); its loop is also timed alone, as the saving is below whole steps' noise.

Interleaved rounds (best of `--rounds`), so drift in the machine's load hits every column alike;
times are this process's CPU time (`clock`), so steps/s are per core.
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
from tdrp_cli.envs import make_env, parse_env_spec
from tdrp_cli.rollout import RandomPolicy, episode_seed, rollout

TASKS = ("Door", "Lift", "NutAssemblySquare", "Wipe", "TwoArmPegInHole")
# CPU time of this process, not wall time: everything here runs in it, single-threaded, and other
# work sharing the cores (a training run beside the bench) then moves the figures far less
clock = time.process_time


def spec_of(task: str, steps: int, **options) -> str:
    return str(parse_env_spec(f"robosuite:{task}").with_options(max_steps=str(steps), **options))


def robosuite_of(env):
    """The robosuite environment under tdrp's gym face."""
    return env.get_wrapper_attr("robosuite_env")


def substeps_of(suite) -> int:
    """Physics steps per control step, as robosuite's step loop counts them."""
    return int(suite.control_timestep / suite.model_timestep)


def once_per_control_step(env) -> None:
    """Patch one env so that its observables are updated at the last substep of each control step
    only: first with the time of the substeps before it, then with that substep's, which is where
    robosuite's per-substep loop samples an observable with no delay at the control rate (the
    step's end). Valid only for such observables (no delay, filter or corruption); the trial of
    setting 3b, used nowhere else."""
    suite = robosuite_of(env)
    substeps = substeps_of(suite)
    every_substep = suite._update_observables
    count = 0

    def update(force: bool = False) -> None:
        nonlocal count
        if force:
            return every_substep(force=True)
        count += 1
        if count % substeps == 0:
            for timestep in (suite.model_timestep * (substeps - 1), suite.model_timestep):
                for observable in suite._observables.values():
                    observable.update(timestep=timestep, obs_cache=suite._obs_cache, force=False)

    suite._update_observables = update


def observable_loop_cost(spec: str, steps: int = 2000) -> tuple[float, float, float]:
    """(microseconds of a control step, of robosuite's observable loop in it, of the once-per-step
    loop): the loops timed alone, since their difference is below the noise of whole steps."""
    env = make_env(spec)
    env.reset(seed=0)
    suite = robosuite_of(env)
    substeps = substeps_of(suite)
    own = suite._update_observables
    start = clock()
    for _ in range(200):
        env.step(np.zeros(env.action_space.shape, np.float32))
    step = (clock() - start) / 200
    costs = []
    for patch in (None, once_per_control_step):
        if patch is not None:
            patch(env)
        update = suite._update_observables
        start = clock()
        for _ in range(steps * substeps):
            update()
        costs.append((clock() - start) / steps)
    suite._update_observables = own
    env.close()
    return step * 1e6, costs[0] * 1e6, costs[1] * 1e6


def episodes_of(spec: str, episodes: int, patch: Callable | None = None) -> tuple[float, float, list]:
    """(seconds to build the env, seconds of stepping, records) of `episodes` seeded random-action
    episodes, unlogged."""
    start = clock()
    env = make_env(spec)
    if patch is not None:
        patch(env)
    policy = RandomPolicy(env)
    built = clock()
    records = [rollout(env, policy, e, episode_seed(0, e)) for e in range(episodes)]
    stepped = clock()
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
    substeps = substeps_of(suite)
    start = clock()
    for _ in range(steps * substeps):
        mujoco.mj_step(model, data)
    seconds = clock() - start
    env.close()
    return steps / seconds


def bench_task(task: str, episode_steps: int, episodes: int, rounds: int, tmp: Path) -> None:
    spec = spec_of(task, episode_steps)
    base = "robosuite's defaults"
    variants = {
        base: lambda: episodes_of(spec, episodes),
        "lite_physics off": lambda: episodes_of(spec_of(task, episode_steps, lite_physics="False"), episodes),
        "observables once per step": lambda: episodes_of(spec, episodes, once_per_control_step),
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
            if name == base:  # what `collect` steps
                unlogged = min(unlogged, built + seconds)
        start = clock()
        summary = collect(CollectConfig(spec, out, policy="random", episodes=episodes, seed=0, force=True))
        logged = min(logged, clock() - start)
    steps = sum(r.length for r in records[base])
    assert summary.steps == steps
    limit = physics_alone(spec, steps)
    step_us, own_us, once_us = observable_loop_cost(f"robosuite:{task}")  # the 500-step horizon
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
        f"  observable loop alone: {own_us:.0f} us of a {step_us:.0f} us step ({own_us / step_us:.1%}); "
        f"once per step: {once_us:.0f} us, saving {(own_us - once_us) / step_us:.1%} of a step"
    )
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
