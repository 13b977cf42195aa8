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
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import partial
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from tdrp_cli.artifacts import check_parent
from tdrp_cli.envs import make_env, parse_env_spec
from tdrp_cli.errors import OptionError, PolicyError
from tdrp_cli.reward.interface import Reward, check_discount
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.callbacks import BestPolicy, Checkpoints, EpisodeStats, TrainProgress, save_atomically, save_checkpoint
from tdrp_cli.rl.presets import LearnerPreset
from tdrp_cli.rl.run_dir import RunDir

# SAC's rollouts are `train_freq` steps long: a row of the learning curve (and a check of the best
# policy, and a count towards online updates) every this many env steps instead.
OFF_POLICY_ROW_STEPS = 1000
ONLINE_FLAGS = {"drop_nonfinite": "--drop-nonfinite"}  # online options not named --online-<key>


@dataclass(frozen=True)
class TrainConfig:
    env: str
    run_dir: Path
    learner: LearnerPreset  # PPOPreset or SACPreset: its `algo` says which learner runs
    preset: str
    timesteps: int = 300_000
    seed: int = 0
    reward_model: Path | None = None
    init_policy: Path | None = None
    online: bool = False
    online_options: dict = field(default_factory=dict)
    checkpoint_every: int = 50_000
    resume: bool = False
    vec_env: str = "auto"  # subproc | dummy | auto (dummy for the maze, whose steps are cheaper than IPC)

    def __post_init__(self) -> None:
        if self.timesteps < 1:
            raise OptionError(f"--timesteps must be >= 1, got {self.timesteps}")
        if self.vec_env not in ("auto", "subproc", "dummy"):
            raise OptionError(f"--vec-env {self.vec_env!r}: expected auto, subproc or dummy")
        if self.checkpoint_every < 1:
            raise OptionError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if self.online_options and not self.online:
            flags = ", ".join(ONLINE_FLAGS.get(k, "--online-" + k) for k in self.online_options)
            raise OptionError(f"{flags}: only with --online")
        if self.online:
            from tdrp_cli.rl.online import OnlineOptions

            OnlineOptions.from_dict(self.online_options)  # a bad value fails here, before any file
        parse_env_spec(self.env)

    def to_dict(self) -> dict:
        return {
            "env": self.env,
            "run_dir": str(self.run_dir),
            "algo": self.algo,
            "preset": self.preset,
            "learner": self.learner.to_dict(),
            "timesteps": self.timesteps,
            "seed": self.seed,
            "reward_model": str(self.reward_model) if self.reward_model else None,
            "init_policy": str(self.init_policy) if self.init_policy else None,
            "online": self.online,
            "online_options": self.online_options,
            "checkpoint_every": self.checkpoint_every,
            "vec_env": self.vec_env_kind,
        }

    @property
    def algo(self) -> str:
        return self.learner.algo

    @property
    def row_steps(self) -> int:
        """Env steps between rows of the learning curve: every PPO rollout makes one (1: each
        rollout end); SAC's are `train_freq` steps long, so a row about every thousand steps."""
        return max(self.learner.rollout_steps, OFF_POLICY_ROW_STEPS) if self.learner.off_policy else 1

    @property
    def vec_env_kind(self) -> str:
        """SubprocVecEnv pays a pipe round trip per step: worth it for robosuite (about 7 ms a step),
        not for the maze (0.1 ms a step; measured 4,700 env steps/s in one process against 1,500 over
        8 processes on 2 cores)."""
        if self.vec_env != "auto":
            return self.vec_env
        return "dummy" if parse_env_spec(self.env).family == "maze" or self.learner.num_envs == 1 else "subproc"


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
    """What validation established: the reward, the online data, the env's obs dim."""

    reward: Reward | None
    logged: object | None
    obs_dim: int


def _validate(config: TrainConfig, reward: Reward | None) -> _Inputs:
    """Every input checked before any file is written: the spec, the reward model and its fit to
    the env and the learner, the online data, the run directory."""
    if reward is None and config.reward_model is not None:
        reward = RewardModel.load(config.reward_model)
    probe = make_env(config.env)  # a bad spec fails here
    obs_dim = probe.observation_space.shape[0]
    probe.close()
    where = config.reward_model or "the reward"
    if reward is not None:
        if reward.obs_dim != obs_dim:
            raise OptionError(
                f"{where}: the reward model takes {reward.obs_dim}-d observations (made on "
                f"{reward.env_spec}), {config.env} gives {obs_dim}-d ones"
            )
        check_discount(reward, config.learner.gamma, str(where))
    logged = None
    if config.online:
        from tdrp_cli.rl.online import OnlineOptions, logged_episodes

        options = OnlineOptions.from_dict(config.online_options)
        logged = logged_episodes(options.data, obs_dim, "drop" if options.drop_nonfinite else "error")
    run = RunDir(config.run_dir, config.algo)
    if config.resume:
        if not run.is_run():
            raise OptionError(f"{run.path}: holds no run to resume (no {run.config.name})")
    elif run.path.exists() and any(run.path.iterdir()):
        raise OptionError(f"{run.path}: already holds files; pass --resume to continue that run, or a new directory")
    else:
        check_parent(run.path)
    return _Inputs(reward, logged, obs_dim)


def _write_records(config: TrainConfig, run: RunDir, reward: Reward | None) -> None:
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    # what the learner was given, after the preset's caps (PPO: batch_size <= n_steps * num_envs)
    used = {k: v for k, v in config.learner.kwargs().items() if k != "policy_kwargs"}
    header = None if reward is None else {"path": str(config.reward_model) if config.reward_model else None}
    if reward is not None:
        header.update(reward.describe())
    resolved = {**config.to_dict(), "learner_used": used, "reward": header, "started": stamp}
    run.write_json(run.resume_config(stamp) if config.resume else run.config, resolved)
    with open(run.command, "a") as stream:
        stream.write(shlex.join(["tdrp", *sys.argv[1:]]) + "\n")
    run.write_json(run.versions, versions())


def _vec_env(config: TrainConfig):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cls = SubprocVecEnv if config.vec_env_kind == "subproc" else DummyVecEnv
    return make_vec_env(
        partial(make_env, config.env), n_envs=config.learner.num_envs, seed=config.seed, vec_env_cls=cls
    )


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
        return PPO("MlpPolicy", env, seed=config.seed, device="cpu", verbose=0, **config.learner.kwargs())
    from tdrp_cli.rl.replay import ShapedReplayBuffer

    return SAC(
        "MlpPolicy",
        env,
        seed=config.seed,
        device="cpu",
        verbose=0,
        replay_buffer_class=ShapedReplayBuffer,
        **config.learner.kwargs(),
    )


def _model(config: TrainConfig, run: RunDir, env):
    from tdrp_cli.policy_file import load_policy

    model = _resumed(config, run, env) if config.resume else _new(config, env)
    if config.learner.off_policy:  # the buffer shapes each sampled batch with the env's current reward model
        model.replay_buffer.reward_source = lambda: env.model
    if config.resume:
        return model
    if config.init_policy is not None:  # skill chaining: the previous skill's weights, this run's settings
        previous = load_policy(config.init_policy, env, config.algo)
        try:
            model.policy.load_state_dict(previous.policy.state_dict())
        except RuntimeError as exc:
            raise PolicyError(
                f"{config.init_policy}: its network does not match --net-arch ({str(exc).splitlines()[0][:120]})"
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


def _build(
    config: TrainConfig, inputs: _Inputs, on_progress: Callable[[TrainProgress], None] | None
) -> tuple[_Session, int]:
    """The shaped env and the learner (a bad --init-policy fails here, before any file is written),
    then the run directory's records and the callbacks; and the steps left."""
    from stable_baselines3.common.logger import configure

    from tdrp_cli.reward.wrapper import ShapedReward

    run = RunDir(config.run_dir, config.algo)
    env = ShapedReward(_vec_env(config), inputs.reward, relabelled=config.learner.off_policy)
    try:
        model = _model(config, run, env)
    except BaseException:
        env.close()
        raise
    run.path.mkdir(exist_ok=True)
    _write_records(config, run, inputs.reward)
    done_steps = model.num_timesteps if config.resume else 0
    if config.resume and run.progress.exists():  # SB3 rewrites it; keep the old rows
        run.progress.rename(run.progress_before(done_steps))
    model.set_logger(configure(str(run.path), ["csv", "tensorboard"]))
    stats = EpisodeStats(run, config.timesteps, on_progress, every=config.row_steps)
    keeper = BestPolicy(stats, run)
    callbacks = [stats, keeper, Checkpoints(run, config.checkpoint_every)]
    if config.online:
        from tdrp_cli.rl.online import OnlineTDRP

        callbacks.append(OnlineTDRP(env, inputs.reward, config.online_options, config.seed, inputs.logged, stats))
    return _Session(run, env, model, stats, keeper, callbacks), max(config.timesteps - done_steps, 0)


def _learn(config: TrainConfig, session: _Session, remaining: int) -> tuple[bool, float]:
    """PPO for `remaining` steps; a SIGINT saves a checkpoint. (interrupted, seconds)"""
    from stable_baselines3.common.callbacks import CallbackList

    model, started, interrupted = session.model, time.perf_counter(), False
    try:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(session.callbacks),
            reset_num_timesteps=not config.resume,
            progress_bar=False,
        )
    except KeyboardInterrupt:
        interrupted = True
        save_checkpoint(model, session.run)
    finally:
        session.env.close()
    return interrupted, time.perf_counter() - started


def _summarise(session: _Session, interrupted: bool, seconds: float) -> TrainSummary:
    """The final policy (unless interrupted) and summary.json."""
    run, model = session.run, session.model
    if not interrupted:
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
    """Run the learner as `config` says; a SIGINT saves a checkpoint and returns (interrupted=True).

    `reward` passes a `Reward` object instead of `config.reward_model` (benchmarks use it for
    distances that are not encoders, such as a maze's true shortest path).
    """
    inputs = _validate(config, reward)
    session, remaining = _build(config, inputs, on_progress)
    if on_start is not None:
        on_start()
    interrupted, seconds = _learn(config, session, remaining)
    return _summarise(session, interrupted, seconds)
