"""The learners `tdrp train` runs and their hyper-parameters per env family.

PPO (the paper): Table 3 for robosuite, a measured preset for the maze. SAC (the authors' code,
robosuite's own benchmark): SB3's defaults, and robosuite's benchmark settings for robosuite.
Every value is a `tdrp train` option: the flag and help of each live on its field here, and the
command builds its options from them (nothing restated by hand)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

from tdrp_cli.envs.spec import MAX_PROCESSES, EnvSpec
from tdrp_cli.errors import OptionError


def setting(default, flag: str, help: str, added_later: bool = False):
    """A preset field that is also a command-line option. An `added_later` setting (one that came
    after runs were recorded) is written into records (config.json, the benches' cache keys) only
    when it is not at its default, so a record made before it existed reads, and is keyed, the same."""
    return field(default=default, metadata={"flag": flag, "help": help, "added_later": added_later})


# SB3's SAC clips a gSDE Gaussian's mean to this (its `clip_mean` default); --squash does the same
SQUASHED_MEAN_CLIP = 2.0


class LearnerPreset:
    """What every learner's preset does: overrides from the command line, checks, a record."""

    algo = ""
    # learns from a replay buffer: the reward is applied to sampled batches (rl/replay.py), the
    # buffer is saved with each checkpoint, and the curve's rows come every so many env steps
    off_policy = False

    def with_overrides(self, **values):
        given = {k: v for k, v in values.items() if v is not None}
        unknown = set(given) - set(asdict(self))
        if unknown:
            flags = ", ".join(sorted(flag_of(name) for name in unknown))
            raise OptionError(f"{flags}: not a setting of --algo {self.algo}")
        preset = replace(self, **given)
        preset.check()
        return preset

    @classmethod
    def from_record(cls, record: dict):
        """The preset a record (`to_dict`) describes."""
        return cls(**{**record, "net_arch": tuple(record["net_arch"])})

    def check(self) -> None:
        for f in fields(self):  # no setting may be NaN or inf, whatever its own rule says
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise OptionError(f"{f.metadata['flag']} must be a finite number, got {value}")
        for ok, message in self.rules():
            if not ok:
                raise OptionError(message)

    def rules(self) -> list[tuple[bool, str]]:
        """The rules of the settings every learner has; each learner adds its own."""
        return [
            (1 <= self.num_envs <= MAX_PROCESSES, f"--num-envs must be in 1..{MAX_PROCESSES} (one process each)"),
            (self.learning_rate > 0, "--lr must be > 0"),
            (0 < self.gamma <= 1, "--gamma must be in (0, 1]"),
            (self.batch_size >= 1, "--batch-size must be >= 1"),
            (all(h >= 1 for h in self.net_arch), "--net-arch sizes must be >= 1"),
        ]

    def to_dict(self) -> dict:
        later = {f.name: f.default for f in fields(self) if f.metadata.get("added_later")}
        values = {k: v for k, v in asdict(self).items() if k not in later or v != later[k]}
        return {**values, "net_arch": list(self.net_arch)}


@dataclass(frozen=True)
class PPOPreset(LearnerPreset):
    algo = "ppo"
    num_envs: int = setting(8, "--num-envs", "Parallel envs (SubprocVecEnv).")
    n_steps: int = setting(32, "--n-steps", "Rollout steps per env.")
    learning_rate: float = setting(1e-4, "--lr", "Learning rate.")
    gamma: float = setting(0.99, "--gamma", "Discount.")
    gae_lambda: float = setting(0.95, "--gae-lambda", "GAE lambda.")
    ent_coef: float = setting(0.0, "--ent-coef", "Entropy coefficient.")
    vf_coef: float = setting(2.0, "--vf-coef", "Value-loss coefficient.")
    batch_size: int = setting(512, "--batch-size", "Minibatch size.")
    n_epochs: int = setting(8, "--n-epochs", "Epochs per update.")
    clip_range: float = setting(0.2, "--clip-range", "PPO clip range.")
    net_arch: tuple[int, ...] = setting((256, 128, 64), "--net-arch", "Policy and value MLP sizes, e.g. 256,128,64.")
    squash: bool = setting(
        False,
        "--squash",
        "Bounded actions: tanh of a state-dependent Gaussian (SB3's gSDE with squash_output), so the "
        "policy's mean cannot drift past the action bounds, where clipped actions stop exploring.",
        added_later=True,
    )
    log_std_init: float = setting(
        0.0,
        "--log-std-init",
        "Initial log standard deviation of the policy's Gaussian (SB3's default 0: std 1).",
        added_later=True,
    )
    clip_mean: float = setting(
        SQUASHED_MEAN_CLIP,
        "--clip-mean",
        "With --squash: the Gaussian's mean is clipped to [-c, c] (SB3's SAC does so with gSDE), "
        "so that it stays where tanh still moves; 0: unclipped, which can overflow PPO's ratio.",
        added_later=True,
    )

    def rules(self) -> list[tuple[bool, str]]:
        return [
            *super().rules(),
            (self.n_steps >= 1, "--n-steps must be >= 1"),
            (-10 <= self.log_std_init <= 2, "--log-std-init must be in [-10, 2]"),
            (self.clip_mean >= 0, "--clip-mean must be >= 0 (0: unclipped)"),
            (self.n_epochs >= 1, "--n-epochs must be >= 1"),
            (self.clip_range > 0, "--clip-range must be > 0"),
            (0 <= self.gae_lambda <= 1, "--gae-lambda must be in [0, 1]"),
            (self.ent_coef >= 0, "--ent-coef must be >= 0"),
            (self.vf_coef >= 0, "--vf-coef must be >= 0"),
        ]

    def kwargs(self) -> dict:
        """What SB3's PPO is given."""
        return {
            "n_steps": self.n_steps,
            "learning_rate": self.learning_rate,
            "gamma": self.gamma,
            "gae_lambda": self.gae_lambda,
            "ent_coef": self.ent_coef,
            "vf_coef": self.vf_coef,
            "batch_size": min(self.batch_size, self.n_steps * self.num_envs),
            "n_epochs": self.n_epochs,
            "clip_range": self.clip_range,
            "policy_kwargs": {
                "net_arch": {"pi": list(self.net_arch), "vf": list(self.net_arch)},
                **({"squash_output": True} if self.squash else {}),
                **({"log_std_init": self.log_std_init} if self.log_std_init else {}),
                **({"clip_mean": self.clip_mean} if self.clipped else {}),
            },
            **({"use_sde": True} if self.squash else {}),
        }

    @property
    def clipped(self) -> bool:
        return self.squash and self.clip_mean > 0

    @property
    def policy(self):
        """SB3's policy class (or its name) for these settings."""
        from tdrp_cli.policies import ClippedMeanPolicy

        return ClippedMeanPolicy if self.clipped else "MlpPolicy"

    def to_dict(self) -> dict:
        """The clip acts only on a squashed policy, and a squashed run recorded before it existed
        was unclipped: so it is recorded when --squash is on and the mean is clipped (a record, or
        a cache key, of a clipped run never matches an unclipped one, old or new)."""
        record = super().to_dict()
        record.pop("clip_mean", None)
        return {**record, "clip_mean": self.clip_mean} if self.clipped else record

    @classmethod
    def from_record(cls, record: dict) -> PPOPreset:
        legacy = {"clip_mean": 0.0} if record.get("squash") and "clip_mean" not in record else {}
        return super().from_record({**record, **legacy})

    @property
    def rollout_steps(self) -> int:
        """Env steps between two updates of the policy."""
        return self.n_steps * self.num_envs


@dataclass(frozen=True)
class SACPreset(LearnerPreset):
    algo = "sac"
    off_policy = True
    num_envs: int = setting(1, "--num-envs", "Parallel envs (SubprocVecEnv).")
    learning_rate: float = setting(3e-4, "--lr", "Learning rate.")
    gamma: float = setting(0.99, "--gamma", "Discount.")
    batch_size: int = setting(256, "--batch-size", "Minibatch size.")
    buffer_size: int = setting(1_000_000, "--buffer-size", "Replay buffer capacity (transitions).")
    learning_starts: int = setting(1000, "--learning-starts", "Env steps of random actions before learning.")
    tau: float = setting(0.005, "--tau", "Target network update rate.")
    train_freq: int = setting(1, "--train-freq", "Env steps (per env) between updates.")
    gradient_steps: int = setting(1, "--gradient-steps", "Gradient steps per update.")
    sac_ent_coef: str = setting("auto", "--sac-ent-coef", "Entropy weight: auto (learned), auto_0.1, or a number.")
    net_arch: tuple[int, ...] = setting((256, 256), "--net-arch", "Policy and value MLP sizes, e.g. 256,128,64.")
    critic_layer_norm: bool = setting(
        False,
        "--critic-layer-norm",
        "LayerNorm after every hidden layer of the Q networks (RLPD): bounds Q on actions the policy "
        "never takes, such as those of --demos.",
        added_later=True,
    )

    def rules(self) -> list[tuple[bool, str]]:
        return [
            *super().rules(),
            (self.buffer_size >= 1, "--buffer-size must be >= 1"),
            (self.learning_starts >= 0, "--learning-starts must be >= 0"),
            (0 < self.tau <= 1, "--tau must be in (0, 1]"),
            (self.train_freq >= 1, "--train-freq must be >= 1"),
            (self.gradient_steps >= 1, "--gradient-steps must be >= 1"),
            (_entropy_ok(self.sac_ent_coef), "--sac-ent-coef must be auto, auto_<number> or a number > 0"),
        ]

    def kwargs(self) -> dict:
        """What SB3's SAC is given."""
        entropy = self.sac_ent_coef if self.sac_ent_coef.startswith("auto") else float(self.sac_ent_coef)
        return {
            "learning_rate": self.learning_rate,
            "gamma": self.gamma,
            "batch_size": self.batch_size,
            "buffer_size": self.buffer_size,
            "learning_starts": self.learning_starts,
            "tau": self.tau,
            "train_freq": self.train_freq,
            "gradient_steps": self.gradient_steps,
            "ent_coef": entropy,
            "policy_kwargs": {"net_arch": list(self.net_arch)},
        }

    @property
    def policy(self):
        """SB3's policy class (or its name) for these settings."""
        from tdrp_cli.policies import LayerNormCriticPolicy

        return LayerNormCriticPolicy if self.critic_layer_norm else "MlpPolicy"

    @property
    def rollout_steps(self) -> int:
        return self.train_freq * self.num_envs


def _entropy_ok(text: str) -> bool:
    number = text[len("auto_") :] if text.startswith("auto_") else None if text == "auto" else text
    if number is None:
        return True
    try:
        return float(number) > 0
    except ValueError:
        return False


def flag_of(name: str) -> str:
    """The command-line flag of a setting, whichever learner has it."""
    for preset_class in LEARNERS.values():
        for f in fields(preset_class):
            if f.name == name:
                return f.metadata["flag"]
    return name


def settings() -> list[tuple[str, str, type, str]]:
    """(field name, flag, type, help) of every command-line setting of every learner, each once."""
    hints = {"int": int, "float": float, "str": str, "bool": bool, "tuple[int, ...]": tuple}
    owners: dict[str, list[str]] = {}
    seen: dict[str, tuple[str, str, type, str]] = {}
    for algo, preset_class in LEARNERS.items():
        for f in fields(preset_class):
            owners.setdefault(f.name, []).append(algo.upper())
            seen.setdefault(f.name, (f.name, f.metadata["flag"], hints[f.type], f.metadata["help"]))
    return [
        (name, flag, kind, text if len(owners[name]) == len(LEARNERS) else f"{text} [{', '.join(owners[name])}]")
        for name, flag, kind, text in seen.values()
    ]


LEARNERS = {"ppo": PPOPreset, "sac": SACPreset}
OFF_POLICY = frozenset(algo for algo, preset_class in LEARNERS.items() if preset_class.off_policy)
PAPER = PPOPreset()  # Table 3 (robosuite)
# Measured on maze:medium (see bench/bench_shaping.py): Table 3 but a larger learning rate and
# rollouts, and the default value-loss weight; the point mass needs far fewer samples than an arm.
MAZE = PPOPreset(n_steps=64, learning_rate=3e-4, vf_coef=0.5)
# `train --squash --log-std-init -1` (the mean clipped by default): the settings that made PPO learn on
# the generated mazes, where its plain Gaussian's mean drifted past the action bounds (bench/LAYOUTS.md)
SQUASHED_NARROW = {"squash": True, "log_std_init": -1.0, "clip_mean": SQUASHED_MEAN_CLIP}
# SB3's defaults but learning after 1,000 random steps (SB3: 100) and one env.
SAC_DEFAULT = SACPreset()
# robosuite's benchmark (rlkit SAC): batch 128, 1 gradient step per env step, 256-256 nets.
SAC_ROBOSUITE = SACPreset(batch_size=128, learning_starts=3300)
PRESETS: dict[str, dict[str, LearnerPreset]] = {
    "ppo": {"paper": PAPER, "maze": MAZE},
    "sac": {"sb3": SAC_DEFAULT, "robosuite": SAC_ROBOSUITE},
}
FAMILY_PRESETS = {"ppo": {"maze": "maze"}, "sac": {"robosuite": "robosuite"}}
DEFAULT_PRESET = {"ppo": "paper", "sac": "sb3"}


def preset_for(spec: EnvSpec, name: str | None = None, algo: str = "ppo") -> tuple[str, LearnerPreset]:
    """The named preset of a learner, or the env family's default one."""
    if algo not in LEARNERS:
        raise OptionError(f"--algo {algo!r}: expected {', '.join(LEARNERS)}")
    if name is None:
        name = FAMILY_PRESETS[algo].get(spec.family, DEFAULT_PRESET[algo])
    if name not in PRESETS[algo]:
        raise OptionError(f"unknown {algo.upper()} preset {name!r}: expected {', '.join(PRESETS[algo])}")
    return name, PRESETS[algo][name]
