"""PPO hyper-parameters per env family: the paper's Table 3 for robosuite, a measured one for the
maze. Every value is a `tdrp train` option: the flag and help of each live on its field here, and
the command builds its options from them (nothing restated by hand)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from tdrp_cli.envs.spec import EnvSpec
from tdrp_cli.errors import OptionError


def setting(default, flag: str, help: str):
    """A preset field that is also a command-line option."""
    return field(default=default, metadata={"flag": flag, "help": help})


@dataclass(frozen=True)
class PPOPreset:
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

    def with_overrides(self, **values) -> PPOPreset:
        given = {k: v for k, v in values.items() if v is not None}
        unknown = set(given) - set(asdict(self))
        if unknown:
            raise OptionError(f"unknown PPO setting(s): {', '.join(sorted(unknown))}")
        preset = replace(self, **given)
        preset.check()
        return preset

    def check(self) -> None:
        rules = [
            (self.n_steps >= 1, "--n-steps must be >= 1"),
            (self.learning_rate > 0, "--lr must be > 0"),
            (0 < self.gamma <= 1, "--gamma must be in (0, 1]"),
            (self.batch_size >= 1, "--batch-size must be >= 1"),
            (self.n_epochs >= 1, "--n-epochs must be >= 1"),
            (self.num_envs >= 1, "--num-envs must be >= 1"),
            (all(h >= 1 for h in self.net_arch), "--net-arch sizes must be >= 1"),
        ]
        for ok, message in rules:
            if not ok:
                raise OptionError(message)

    def ppo_kwargs(self) -> dict:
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
            "policy_kwargs": {"net_arch": {"pi": list(self.net_arch), "vf": list(self.net_arch)}},
        }

    def to_dict(self) -> dict:
        return {**asdict(self), "net_arch": list(self.net_arch)}


def settings(preset_class: type = PPOPreset) -> list[tuple[str, str, type, str]]:
    """(field name, flag, type, help) of every command-line setting of a preset class."""
    hints = {"int": int, "float": float, "tuple[int, ...]": tuple}
    return [(f.name, f.metadata["flag"], hints[f.type], f.metadata["help"]) for f in fields(preset_class)]


PAPER = PPOPreset()  # Table 3 (robosuite)
# Measured on maze:medium (see bench/bench_shaping.py): Table 3 but a larger learning rate and
# rollouts, and the default value-loss weight; the point mass needs far fewer samples than an arm.
MAZE = PPOPreset(n_steps=64, learning_rate=3e-4, vf_coef=0.5)
PRESETS = {"paper": PAPER, "maze": MAZE}


def preset_for(spec: EnvSpec, name: str | None = None) -> tuple[str, PPOPreset]:
    """The named preset, or the env family's default one."""
    if name is None:
        name = "maze" if spec.family == "maze" else "paper"
    if name not in PRESETS:
        raise OptionError(f"unknown PPO preset {name!r}: expected {', '.join(PRESETS)}")
    return name, PRESETS[name]
