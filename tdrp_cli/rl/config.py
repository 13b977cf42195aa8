"""What a `tdrp train` run is (TrainConfig), and how `--resume` reads it back.

A run directory's config.json is the record of its first start. `--resume` continues that run, so
its configuration comes from the record, not from the command line's defaults: an option given
again must agree with it, except the few a resumed run may change (how long it runs, how often it
saves, how its envs are stepped). Anything else would mix two set-ups in one learning curve.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from tdrp_cli.envs import parse_env_spec
from tdrp_cli.errors import OptionError
from tdrp_cli.rl.presets import LEARNERS, LearnerPreset, flag_of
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
    shaping: str = "fixed"  # fixed: the reward model's shaping as it is; bipars: a learned weight (rl/bipars.py)
    goals: Path | None = None  # --bipars-f euclid: the goals file whose raw goal states f measures to
    bipars_options: dict = field(default_factory=dict)  # --bipars-*: see BiparsOptions
    demos: tuple[Path, ...] = ()  # SAC: logged episodes a share of every batch is drawn from (rl/demos.py)
    demo_ratio: float | None = None  # that share; None: DEFAULT_DEMO_RATIO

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
        self._check_shaping()
        self._check_demos()
        parse_env_spec(self.env)

    def _check_demos(self) -> None:
        from tdrp_cli.rl.demos import check_demo_ratio

        object.__setattr__(self, "demos", tuple(Path(p) for p in self.demos))
        if not self.demos:
            if self.demo_ratio is not None:
                raise OptionError("--demo-ratio: only with --demos")
            return
        if not self.learner.off_policy:
            raise OptionError(
                f"--demos: SAC only (its batches are sampled from a replay buffer), not --algo {self.algo}"
            )
        check_demo_ratio(self.sampled_demo_ratio)

    @property
    def sampled_demo_ratio(self) -> float:
        """The share of each SAC batch drawn from --demos."""
        from tdrp_cli.rl.demos import DEFAULT_DEMO_RATIO

        return DEFAULT_DEMO_RATIO if self.demo_ratio is None else self.demo_ratio

    def _check_shaping(self) -> None:
        from tdrp_cli.rl.bipars import SHAPINGS, BiparsOptions

        if self.shaping not in SHAPINGS:
            raise OptionError(f"--shaping {self.shaping!r}: expected {' or '.join(SHAPINGS)}")
        if self.shaping != "bipars":
            given = ["--goals"] * (self.goals is not None) + [f"--bipars-{k}" for k in self.bipars_options]
            if given:
                raise OptionError(f"{', '.join(given)}: only with --shaping bipars")
            return
        if self.algo != "ppo":
            raise OptionError(
                f"--shaping bipars: PPO only (its upper level steps on each PPO rollout), not --algo {self.algo}"
            )
        if self.online:
            raise OptionError("--shaping bipars: not with --online (the shaping is learned one way or the other)")
        BiparsOptions.from_dict(self.bipars_options)  # a bad value fails here, before any file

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
            **self._shaping_record(),
            **self._demos_record(),
        }

    def _demos_record(self) -> dict:
        """The demos and their share, where a run has them; nothing otherwise (so a record made
        before the option existed reads, and a benchmark's cache key stays, the same)."""
        if not self.demos:
            return {}
        return {"demos": [str(p) for p in self.demos], "demo_ratio": self.sampled_demo_ratio}

    def _shaping_record(self) -> dict:
        """A bipars run's shaping (the options resolved); nothing for a fixed one, so a record made
        before the option existed reads, and a benchmark's cache key stays, the same."""
        if self.shaping == "fixed":
            return {}
        from tdrp_cli.rl.bipars import BiparsOptions

        return {
            "shaping": self.shaping,
            "goals": str(self.goals) if self.goals else None,
            "bipars_options": BiparsOptions.from_dict(self.bipars_options).to_dict(),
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

    @classmethod
    def from_record(cls, record: dict, run_dir: Path) -> TrainConfig:
        """The config a run directory's config.json records (the directory as it is named now)."""
        learner = LEARNERS[record["algo"]].from_record(record["learner"])
        return cls(
            env=record["env"],
            run_dir=run_dir,
            learner=learner,
            preset=record["preset"],
            timesteps=record["timesteps"],
            seed=record["seed"],
            reward_model=Path(record["reward_model"]) if record["reward_model"] else None,
            init_policy=Path(record["init_policy"]) if record["init_policy"] else None,
            online=record["online"],
            online_options=record["online_options"],
            checkpoint_every=record["checkpoint_every"],
            resume=True,
            vec_env=record["vec_env"],
            shaping=record.get("shaping", "fixed"),
            goals=Path(record["goals"]) if record.get("goals") else None,
            bipars_options=record.get("bipars_options", {}),
            demos=tuple(Path(p) for p in record.get("demos", ())),
            demo_ratio=record.get("demo_ratio"),
        )


# what `--resume` may change in a run; everything else is the run's own, as config.json records it
RESUME_MAY_CHANGE = frozenset({"timesteps", "checkpoint_every", "vec_env", "resume", "run_dir"})
FLAGS = {
    "env": "ENV",
    "algo": "--algo",
    "preset": "--preset",
    "seed": "--seed",
    "reward_model": "--reward-model",
    "init_policy": "--init-policy",
    "online": "--online",
    "online_options": "--online-*",
    "shaping": "--shaping",
    "bipars_options": "--bipars-*",
    "demos": "--demos",
    "demo_ratio": "--demo-ratio",
}


def read_record(run: RunDir) -> dict:
    """The run's config.json, checked to make a TrainConfig."""
    if not run.is_run():
        raise OptionError(f"{run.path}: holds no run to resume (no {run.config.name})")
    try:
        record = json.loads(run.config.read_text())
        TrainConfig.from_record(record, run.path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise OptionError(f"{run.config}: not a readable run record ({type(exc).__name__}: {exc})") from None
    return record


def resume_config(run_dir: Path, **given) -> TrainConfig:
    """The recorded config of the run in `run_dir`, with the options given on the command line
    (`given`: TrainConfig fields, `learner` a dict of the learner settings given); `check_resume`
    then refuses any that contradicts the record."""
    run = RunDir(run_dir)
    recorded = TrainConfig.from_record(read_record(run), run_dir)
    algo = given.pop("algo", recorded.algo)
    if algo != recorded.algo:
        raise _contradiction("--algo", algo, recorded.algo, run)
    if given.get("shaping", recorded.shaping) != recorded.shaping:  # before the other shaping options' checks
        raise _contradiction("--shaping", given["shaping"], recorded.shaping, run)
    learner = recorded.learner.with_overrides(**given.pop("learner", {}))
    for options in ("online_options", "bipars_options"):  # one option given again: the others as recorded
        if options in given:
            given[options] = {**getattr(recorded, options), **given[options]}
    return replace(recorded, learner=learner, **given)


def file_fingerprint(path: Path) -> str:
    """A file's identity (a reward model, goals, demos), so a resumed run knows it has the same one
    wherever it moved."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def reward_header(config: TrainConfig, reward) -> dict | None:
    """What config.json records of the reward: its file (and the file's fingerprint) and description."""
    if reward is None:
        return None
    header = {"path": str(config.reward_model) if config.reward_model else None}
    if config.reward_model is not None:
        header["sha256"] = file_fingerprint(config.reward_model)
    return {**header, **reward.describe()}


def check_resume(config: TrainConfig, record: dict, run: RunDir) -> None:
    """`config` agrees with the run's `record` (`read_record`) on everything a resume may not
    change (the reward: `check_same_reward`); else the contradicting option, named."""
    now = config.to_dict()
    if config.shaping != record.get("shaping", "fixed"):
        raise _contradiction("--shaping", config.shaping, record.get("shaping", "fixed"), run)
    # the reward's files may move: the reward header's fingerprints say whether they are the same
    # and so may the demos': `check_same_demos` compares their fingerprints
    for key in sorted(set(record) & set(now) - RESUME_MAY_CHANGE - {"learner", "reward_model", "goals", "demos"}):
        if now[key] != record[key]:
            raise _contradiction(FLAGS.get(key, key), now[key], record[key], run)
    for key, value in now["learner"].items():
        if value != record["learner"].get(key):
            raise _contradiction(flag_of(key), value, record["learner"].get(key), run)


def check_same_reward(config: TrainConfig, header: dict | None, record: dict, run: RunDir) -> None:
    """The same reward as the run's first start (`header`: what `reward_header` says of the
    reward now; `record`: the run's config.json): the same file contents where both were files
    (it may have moved), else the same description (a reward given as an object)."""
    before = record.get("reward")
    if (before is None) != (header is None):
        raise _contradiction("--reward-model", config.reward_model, record["reward_model"], run)
    if header is None:
        return
    if "sha256" in before and "sha256" in header:
        same = before["sha256"] == header["sha256"]
    else:
        drop = ("path", "sha256")
        same = {k: v for k, v in json.loads(json.dumps(header)).items() if k not in drop} == {
            k: v for k, v in before.items() if k not in drop
        }
    if not same and config.goals is not None:
        raise OptionError(
            f"--goals {config.goals}: not the goals the run in {run.path} was started with "
            f"({record.get('goals')}); a resumed run keeps its reward"
        )
    if not same:
        raise OptionError(
            f"--reward-model {config.reward_model}: not the reward model the run in {run.path} was started "
            f"with ({record['reward_model']}); a resumed run keeps its reward"
        )


def demos_header(demos) -> dict | None:
    """What config.json records of the --demos (`demos`: their DemoTransitions): each file's
    fingerprint and how many transitions they hold."""
    if demos is None:
        return None
    return {
        "sha256": [file_fingerprint(p) for p in demos.shards],
        "transitions": len(demos),
        "episodes": demos.episodes,
    }


def check_same_demos(config: TrainConfig, header: dict | None, record: dict, run: RunDir) -> None:
    """The same demos as the run's first start, wherever their files moved (their share is a
    config field, which `check_resume` compares)."""
    before = record.get("demos_data")
    if (before is None) != (header is None) or (header is not None and header["sha256"] != before["sha256"]):
        given = " ".join(map(str, config.demos)) or "none"
        raise OptionError(
            f"--demos {given}: not the demos the run in {run.path} was started with "
            f"({' '.join(record.get('demos', [])) or 'none'}); a resumed run keeps its demos"
        )


def _contradiction(flag: str, given, recorded, run: RunDir) -> OptionError:
    return OptionError(
        f"{flag} {given}: the run in {run.path} was started with {recorded} ({run.config.name}); "
        "--resume continues the run as it was started, so leave the option out or start a new run"
    )
