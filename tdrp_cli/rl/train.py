"""`tdrp train`: PPO or SAC (stable-baselines3) on an env spec, with or without a shaped reward.

A run directory (rl/run_dir.py) holds everything about the run: the resolved config, the command,
the versions, periodic checkpoints, the final policy (plain `PPO.load` reads it), SB3's progress
log and TensorBoard logs, and tdrp's learning curve. `resume` continues from the newest
checkpoint. `train` is four steps: validate (every input checked before any file is written),
build (env, reward, learner, callbacks), learn, summarise.
"""

from __future__ import annotations

import platform
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import partial
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from tdrp_cli.artifacts import check_parent
from tdrp_cli.envs import make_env
from tdrp_cli.errors import OptionError, PolicyError
from tdrp_cli.interrupt import StopFlag, ignore_stop_signals
from tdrp_cli.reward.interface import Reward, check_discount, check_fits
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.callbacks import (
    BestPolicy,
    Checkpoints,
    EpisodeStats,
    StopOnSignal,
    TrainProgress,
    save_atomically,
    save_checkpoint,
)
from tdrp_cli.rl.config import (
    TrainConfig,
    check_resume,
    check_same_demos,
    check_same_reward,
    demos_header,
    read_record,
    reward_header,
)
from tdrp_cli.rl.run_dir import RunDir


@dataclass(frozen=True)
class TrainSummary:
    run_dir: Path
    policy: Path
    timesteps: int
    episodes: int
    success_rate: float
    raw_return: float
    shaped_return: float
    seconds: float
    interrupted: bool
    best_policy: Path | None = None  # best.zip: the best training success rate's policy
    best_success_rate: float = 0.0
    best_at: int | None = None
    stopped_by: str | None = None  # the signal that interrupted the run (SIGINT, SIGTERM)
    checkpoint: Path | None = None  # what an interrupted run kept: its checkpoint at `timesteps`
    diverged_at: int | None = None  # env steps at which the policy's weights became NaN or inf


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for package in (
        "tdrp-cli",
        "torch",
        "stable-baselines3",
        "gymnasium",
        "gymnasium-robotics",
        "mujoco",
        "robosuite",
        "numpy",
    ):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            out[package] = "absent"
    return out


@dataclass
class _Inputs:
    """What validation established: the reward and what config.json records of it, the online
    data, the env's obs dim, the demos SAC samples from and what config.json records of them."""

    reward: Reward | None
    reward_header: dict | None
    logged: object | None
    obs_dim: int
    demos: object | None = None  # rl/demos.py's DemoTransitions
    demos_header: dict | None = None


def _validate(config: TrainConfig, reward: Reward | None) -> _Inputs:
    """Every input checked before any file is written: the spec, the reward model and its fit to
    the env and the learner, the online data, the run directory (resumed: its record first)."""
    run = RunDir(config.run_dir, config.algo)
    record = read_record(run) if config.resume else None
    if record is not None:
        check_resume(config, record, run)
    if reward is None and config.reward_model is not None:
        reward = RewardModel.load(config.reward_model)
    if config.shaping == "bipars":  # r + z_phi(s) * f: f from the reward, or from goal states
        from tdrp_cli.rl.bipars import bipars_reward

        reward = bipars_reward(config, reward)
    header = reward_header(config, reward)  # what config.json records of it (a file is hashed once)
    if record is not None:
        check_same_reward(config, header, record, run)
    probe = make_env(config.env)  # a bad spec fails here
    obs_dim = probe.observation_space.shape[0]
    try:
        where = config.reward_model or "the reward"
        if reward is not None:  # the reward's checks before the demos are read: they cost nothing
            check_fits(reward, obs_dim, config.env, where)
            check_discount(reward, config.learner.gamma, str(where))
        demos = None
        if config.demos:
            from tdrp_cli.rl.demos import demo_transitions

            demos = demo_transitions(config.demos, config.env, probe)
    finally:
        probe.close()
    logged = None
    if config.online:
        from tdrp_cli.rl.online import OnlineOptions, logged_episodes

        options = OnlineOptions.from_dict(config.online_options)
        logged = logged_episodes(options.data, obs_dim, "drop" if options.drop_nonfinite else "error")
    demos_record = demos_header(demos)
    if record is not None:
        check_same_demos(config, demos_record, record, run)
    if not config.resume:
        if run.path.exists() and any(run.path.iterdir()):
            raise OptionError(
                f"{run.path}: already holds files; pass --resume to continue that run, or a new directory"
            )
        check_parent(run.path)
    return _Inputs(reward, header, logged, obs_dim, demos, demos_record)


def _write_records(config: TrainConfig, run: RunDir, inputs: _Inputs) -> None:
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    # what the learner was given, after the preset's caps (PPO: batch_size <= n_steps * num_envs)
    used = {k: v for k, v in config.learner.kwargs().items() if k != "policy_kwargs"}
    resolved = {**config.to_dict(), "learner_used": used, "reward": inputs.reward_header, "started": stamp}
    if inputs.demos_header is not None:
        resolved["demos_data"] = inputs.demos_header
    run.write_json(run.resume_config(stamp) if config.resume else run.config, resolved)
    with open(run.command, "a") as stream:
        stream.write(shlex.join(["tdrp", *sys.argv[1:]]) + "\n")
    run.write_json(run.versions, versions())


def _vec_env(config: TrainConfig):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if config.vec_env_kind == "subproc":
        cls, factory = SubprocVecEnv, partial(_worker_env, config.env)
    else:
        cls, factory = DummyVecEnv, partial(make_env, config.env)
    return make_vec_env(factory, n_envs=config.learner.num_envs, seed=config.seed, vec_env_cls=cls)


def _worker_env(spec: str):
    """An env in a SubprocVecEnv worker, deaf to the stop signals: the parent stops between two
    steps and closes its workers once the checkpoint is written."""
    ignore_stop_signals()
    return make_env(spec)


def _resumed(config: TrainConfig, run: RunDir, env):
    """The learner of the newest complete checkpoint; SAC with its replay buffer restored."""
    from tdrp_cli.policy_file import load_policy

    checkpoint = run.latest_checkpoint()
    if checkpoint is None:
        raise OptionError(f"{run.path}: no checkpoint to resume from")
    if config.algo == "ppo":
        model = load_policy(checkpoint, env, "ppo")
        model.set_env(env)
        return model
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    from tdrp_cli.rl.replay import ShapedReplayBuffer, load_buffer

    own = {
        "replay_buffer_class": ShapedReplayBuffer,
        "train_freq": TrainFreq(config.learner.train_freq, TrainFrequencyUnit.STEP),
    }
    model = load_policy(checkpoint, env, "sac", own)
    model.set_env(env)
    load_buffer(model.replay_buffer, run.replay(int(model.num_timesteps)))
    return model


def _new(config: TrainConfig, env):
    from stable_baselines3 import PPO, SAC

    if config.algo == "ppo":
        return PPO(config.learner.policy, env, seed=config.seed, device="cpu", verbose=0, **config.learner.kwargs())
    from tdrp_cli.rl.replay import ShapedReplayBuffer

    return SAC(
        config.learner.policy,
        env,
        seed=config.seed,
        device="cpu",
        verbose=0,
        replay_buffer_class=ShapedReplayBuffer,
        **config.learner.kwargs(),
    )


def _model(config: TrainConfig, run: RunDir, env, demos=None):
    from tdrp_cli.policy_file import load_policy

    model = _resumed(config, run, env) if config.resume else _new(config, env)
    if config.learner.off_policy:  # the buffer shapes each sampled batch with the env's current reward model
        model.replay_buffer.reward_source = lambda: env.model
        model.replay_buffer.mix_demos(demos, config.sampled_demo_ratio)
    if config.resume:
        return model
    if config.init_policy is not None:  # skill chaining: the previous skill's weights, this run's settings
        previous = load_policy(config.init_policy, env, config.algo)
        try:
            model.policy.load_state_dict(previous.policy.state_dict())
        except RuntimeError as exc:
            raise PolicyError(
                f"{config.init_policy}: its network does not match this run's (--net-arch; SAC: "
                f"--critic-layer-norm) ({str(exc).splitlines()[0][:120]})"
            ) from None
    return model


@dataclass
class _Session:
    """A built run: its directory, the shaped env, the learner and the callbacks that watch it."""

    run: RunDir
    env: object
    model: object
    stats: EpisodeStats
    keeper: BestPolicy
    callbacks: list
    extra_state: Callable[[int], None] | None = None  # what a checkpoint keeps beside the learner


def _build(
    config: TrainConfig, inputs: _Inputs, on_progress: Callable[[TrainProgress], None] | None
) -> tuple[_Session, int]:
    """The shaped env and the learner (a bad --init-policy fails here, before any file is written),
    then the run directory's records and the callbacks; and the steps left."""
    from stable_baselines3.common.logger import configure

    from tdrp_cli.reward.wrapper import ShapedReward

    run = RunDir(config.run_dir, config.algo)
    env = ShapedReward(_vec_env(config), inputs.reward, relabelled=config.learner.off_policy)
    bipars = None
    if config.shaping == "bipars":  # the policy observes (s, z_phi(s)); rl/bipars.py
        from tdrp_cli.rl.bipars import Bipars, BiparsOptions

        bipars = Bipars(inputs.obs_dim, BiparsOptions.from_dict(config.bipars_options), config.learner, config.seed)
        env = bipars.observed(env, inputs.reward)
    try:
        model = _model(config, run, env, inputs.demos)
        if bipars is not None and config.resume:
            bipars.resume(run, int(model.num_timesteps), env)
    except BaseException:
        env.close()
        raise
    run.path.mkdir(exist_ok=True)
    _write_records(config, run, inputs)
    done_steps = model.num_timesteps if config.resume else 0
    if config.resume and run.progress.exists():  # SB3 rewrites it; keep the old rows
        run.progress.rename(run.progress_before(done_steps))
    model.set_logger(configure(str(run.path), ["csv", "tensorboard"]))
    stats = EpisodeStats(run, config.timesteps, on_progress, every=config.row_steps)
    keeper = BestPolicy(stats, run)
    extra = None if bipars is None else (lambda steps: bipars.save(run.bipars_state(steps)))
    callbacks = [stats, keeper, Checkpoints(run, config.checkpoint_every, extra)]
    if bipars is not None:
        from tdrp_cli.rl.bipars import BiparsCallback

        callbacks.append(BiparsCallback(bipars, env, run))
    if config.online:
        from tdrp_cli.rl.online import OnlineTDRP

        callbacks.append(OnlineTDRP(env, inputs.reward, config.online_options, config.seed, inputs.logged, stats))
    session = _Session(run, env, model, stats, keeper, callbacks, extra)
    return session, max(config.timesteps - done_steps, 0)


def _learn(config: TrainConfig, session: _Session, remaining: int) -> tuple[StopFlag, Path | None, bool, float]:
    """The learner for `remaining` steps. SIGINT or SIGTERM ends it at the next env step and a
    checkpoint is written, with a second signal held off until it is complete. A policy whose
    weights become non-finite ends it too (SB3 then fails on a NaN distribution). (the flag, the
    checkpoint of an interrupted run, whether it diverged, seconds)"""
    from stable_baselines3.common.callbacks import CallbackList

    model, started, stop, checkpoint, diverged = session.model, time.perf_counter(), StopFlag(), None, False
    with stop.held():
        try:
            model.learn(
                total_timesteps=remaining,
                callback=CallbackList([*session.callbacks, StopOnSignal(stop)]),
                reset_num_timesteps=not config.resume,
                progress_bar=False,
            )
            if stop.stopped:
                checkpoint = save_checkpoint(model, session.run, session.extra_state)
        except ValueError:
            if all(bool(p.isfinite().all()) for p in model.policy.parameters()):
                raise
            diverged = True
        finally:
            session.env.close()
    return stop, checkpoint, diverged, time.perf_counter() - started


def _summarise(
    session: _Session, stop: StopFlag, checkpoint: Path | None, diverged: bool, seconds: float
) -> TrainSummary:
    """The final policy (unless interrupted or diverged) and summary.json."""
    run, model, interrupted = session.run, session.model, stop.stopped
    if not interrupted and not diverged:
        save_atomically(model, run.policy)
    summary = session.stats.summary()
    best = session.keeper.best
    result = TrainSummary(
        run.path,
        run.policy,
        int(model.num_timesteps),
        session.stats.episodes,
        summary["success_rate"],
        summary["raw_return"],
        summary["shaped_return"],
        seconds,
        interrupted,
        run.best_policy if best["timesteps"] is not None else None,
        best["success_rate"],
        best["timesteps"],
        stop.signal_name,
        checkpoint,
        int(model.num_timesteps) if diverged else None,
    )
    paths = {key: str(value) for key, value in result.__dict__.items() if isinstance(value, Path)}
    run.write_json(run.summary, {**result.__dict__, **paths})
    return result


def train(
    config: TrainConfig,
    on_progress: Callable[[TrainProgress], None] | None = None,
    on_start: Callable[[], None] | None = None,
    reward: Reward | None = None,
) -> TrainSummary:
    """Run the learner as `config` says; SIGINT or SIGTERM saves a checkpoint and returns
    (interrupted=True, stopped_by the signal's name); a policy gone NaN returns diverged_at (its
    curve, episode log and best.zip are kept; there is no final policy).

    `reward` passes a `Reward` object instead of `config.reward_model` (benchmarks use it for
    distances that are not encoders, such as a maze's true shortest path).
    """
    inputs = _validate(config, reward)
    session, remaining = _build(config, inputs, on_progress)
    if on_start is not None:
        on_start()
    stop, checkpoint, diverged, seconds = _learn(config, session, remaining)
    return _summarise(session, stop, checkpoint, diverged, seconds)
