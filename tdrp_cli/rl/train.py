"""`tdrp train`: PPO (stable-baselines3) on an env spec, with or without a TDRP reward model.

A run directory holds everything about the run: the resolved config, the command, the versions,
periodic checkpoints, the final policy (`policy.zip`, plain `PPO.load` reads it), SB3's
`progress.csv` and TensorBoard logs, and `curve.csv` (success rate, raw and shaped return).
`resume` continues from the newest checkpoint.
"""

from __future__ import annotations

import json
import platform
import re
import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import partial
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from tdrp_cli.envs import make_env, parse_env_spec
from tdrp_cli.errors import OptionError, PolicyError
from tdrp_cli.outputs import check_parent
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.callbacks import (
    BEST_POLICY,
    BestPolicy,
    Checkpoints,
    EpisodeStats,
    TrainProgress,
    save_atomically,
)
from tdrp_cli.rl.presets import PPOPreset

CHECKPOINTS = "checkpoints"
POLICY = "policy.zip"
_CHECKPOINT = re.compile(r"ppo_(\d+)_steps\.zip$")


@dataclass(frozen=True)
class TrainConfig:
    env: str
    run_dir: Path
    ppo: PPOPreset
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
            raise OptionError(f"{', '.join('--online-' + k for k in self.online_options)}: only with --online")
        if self.online:
            from tdrp_cli.rl.online import OnlineOptions

            OnlineOptions.from_dict(self.online_options)  # a bad value fails here, before any file
        parse_env_spec(self.env)

    def to_dict(self) -> dict:
        return {
            "env": self.env,
            "run_dir": str(self.run_dir),
            "preset": self.preset,
            "ppo": self.ppo.to_dict(),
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
    def vec_env_kind(self) -> str:
        """SubprocVecEnv pays a pipe round trip per step: worth it for robosuite (about 7 ms a step),
        not for the maze (0.1 ms a step; measured 4,700 env steps/s in one process against 1,500 over
        8 processes on 2 cores)."""
        if self.vec_env != "auto":
            return self.vec_env
        return "dummy" if parse_env_spec(self.env).family == "maze" or self.ppo.num_envs == 1 else "subproc"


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


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = [
        (int(m.group(1)), p)
        for p in (run_dir / CHECKPOINTS).glob("ppo_*_steps.zip")
        if (m := _CHECKPOINT.search(p.name))
    ]
    return max(found)[1] if found else None


def _prepare_run_dir(config: TrainConfig) -> None:
    run = config.run_dir
    if config.resume:
        if not (run / "config.json").is_file():
            raise OptionError(f"{run}: holds no run to resume (no config.json)")
        return
    if run.exists() and any(run.iterdir()):
        raise OptionError(f"{run}: already holds files; pass --resume to continue that run, or use a new directory")
    check_parent(run)
    run.mkdir(exist_ok=True)


def _write_records(config: TrainConfig, reward_header: dict | None) -> None:
    run = config.run_dir
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    # what PPO was given, after the preset's caps (batch_size <= n_steps * num_envs)
    used = {k: v for k, v in config.ppo.ppo_kwargs().items() if k != "policy_kwargs"}
    resolved = {**config.to_dict(), "ppo_used": used, "reward": reward_header, "started": stamp}
    name = "config.json" if not config.resume else f"config.resume-{stamp.replace(':', '')}.json"
    (run / name).write_text(json.dumps(resolved, indent=2) + "\n")
    with open(run / "command.txt", "a") as stream:
        stream.write(shlex.join(["tdrp", *sys.argv[1:]]) + "\n")
    (run / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")


def _vec_env(config: TrainConfig):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cls = SubprocVecEnv if config.vec_env_kind == "subproc" else DummyVecEnv
    return make_vec_env(partial(make_env, config.env), n_envs=config.ppo.num_envs, seed=config.seed, vec_env_cls=cls)


def _model(config: TrainConfig, env):
    from stable_baselines3 import PPO

    from tdrp_cli.rl.policy_io import load_ppo

    if config.resume:
        checkpoint = latest_checkpoint(config.run_dir)
        if checkpoint is None:
            raise OptionError(f"{config.run_dir}: no checkpoint to resume from")
        model = load_ppo(checkpoint, env)
        model.set_env(env)
        return model
    model = PPO("MlpPolicy", env, seed=config.seed, device="cpu", verbose=0, **config.ppo.ppo_kwargs())
    if config.init_policy is not None:  # skill chaining: the previous skill's weights, this run's settings
        previous = load_ppo(config.init_policy, env)
        try:
            model.policy.load_state_dict(previous.policy.state_dict())
        except RuntimeError as exc:
            raise PolicyError(
                f"{config.init_policy}: its network does not match --net-arch ({str(exc).splitlines()[0][:120]})"
            ) from None
    return model


def train(
    config: TrainConfig,
    on_progress: Callable[[TrainProgress], None] | None = None,
    on_start: Callable[[], None] | None = None,
    reward: RewardModel | None = None,
) -> TrainSummary:
    """Run PPO as `config` says; a SIGINT saves a checkpoint and returns (interrupted=True).

    `reward` passes a reward model object instead of `config.reward_model` (benchmarks use it for
    distances that are not encoders, such as a maze's true shortest path).
    """
    import time

    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure

    from tdrp_cli.reward.wrapper import ShapedReward

    if reward is None and config.reward_model is not None:
        reward = RewardModel.load(config.reward_model)
    probe = make_env(config.env)  # a bad spec or a mismatched reward model fails before any file is written
    obs_dim = probe.observation_space.shape[0]
    probe.close()
    if reward is not None and reward.obs_dim != obs_dim:
        raise OptionError(
            f"{config.reward_model}: the reward model takes {reward.obs_dim}-d observations (made on "
            f"{reward.env_spec}), {config.env} gives {obs_dim}-d ones"
        )
    logged = None
    if config.online:
        from tdrp_cli.rl.online import OnlineOptions, logged_episodes

        logged = logged_episodes(OnlineOptions.from_dict(config.online_options).data, obs_dim)
    _prepare_run_dir(config)
    reward_header = (
        None
        if reward is None
        else {
            "path": str(config.reward_model) if config.reward_model else None,
            "lambda": reward.lam,
            "form": reward.form,
            "mode": reward.mode,
            "gamma": reward.gamma,
            "env_spec": reward.env_spec,
        }
    )
    _write_records(config, reward_header)
    env = ShapedReward(_vec_env(config), reward)
    model = _model(config, env)
    done_steps = model.num_timesteps if config.resume else 0
    remaining = max(config.timesteps - done_steps, 0)
    if config.resume and (config.run_dir / "progress.csv").exists():  # SB3 rewrites it; keep the old rows
        (config.run_dir / "progress.csv").rename(config.run_dir / f"progress.before-{done_steps}.csv")
    model.set_logger(configure(str(config.run_dir), ["csv", "tensorboard"]))
    stats = EpisodeStats(config.run_dir / "curve.csv", config.timesteps, on_progress)
    keeper = BestPolicy(stats, config.run_dir)
    callbacks = [stats, keeper, Checkpoints(config.run_dir / CHECKPOINTS, config.checkpoint_every)]
    if config.online:
        from tdrp_cli.rl.online import OnlineTDRP

        callbacks.append(OnlineTDRP(env, reward, config.online_options, seed=config.seed, logged=logged))
    if on_start is not None:
        on_start()
    started, interrupted = time.perf_counter(), False
    try:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            reset_num_timesteps=not config.resume,
            progress_bar=False,
        )
    except KeyboardInterrupt:
        interrupted = True
        save_atomically(model, config.run_dir / CHECKPOINTS / f"ppo_{model.num_timesteps}_steps.zip")
    finally:
        env.close()
    seconds = time.perf_counter() - started
    policy = config.run_dir / POLICY
    if not interrupted:
        save_atomically(model, policy)
    summary = stats.summary()
    best = keeper.best
    result = TrainSummary(
        config.run_dir,
        policy,
        int(model.num_timesteps),
        stats.episodes,
        summary["success_rate"],
        summary["raw_return"],
        summary["shaped_return"],
        seconds,
        interrupted,
        config.run_dir / BEST_POLICY if best["timesteps"] is not None else None,
        best["success_rate"],
        best["timesteps"],
    )
    paths = {key: str(value) for key, value in result.__dict__.items() if isinstance(value, Path)}
    (config.run_dir / "summary.json").write_text(json.dumps({**result.__dict__, **paths}, indent=2) + "\n")
    return result
