"""BiPaRS, the paper's learned-shaping baseline (Hu et al. 2020, "Learning to Utilize Shaping
Rewards: A New Approach of Reward Shaping", NeurIPS, arXiv 2011.02669), with its explicit-mapping
(EM) gradient, on SB3's PPO.

BiPaRS is bi-level. For a GIVEN shaping function f the lower level trains the policy on
r~(s, a) = r(s, a) + z_phi(s) * f(s, a), and the upper level moves the weight function z_phi to
maximise the TRUE return J = E[sum_t gamma^t r(s_t, a_t)] of the policy the lower level makes. The
paper's gradient of the upper level is a policy gradient on the true reward,

    grad_phi J = E_{s ~ rho^pi, a ~ pi} [ grad_phi log pi_theta(a | s) * Q_true(s, a) ],

in which the policy depends on phi only through its training. EM (their first approximation)
makes that dependence explicit: the shaping weight is an input of the policy, pi_theta(a | s, z)
with z = z_phi(s), so the chain rule gives grad_phi pi = grad_z pi * grad_phi z_phi(s), and

    grad_phi J ~ E [ grad_z log pi_theta(a | s, z)|_{z = z_phi(s)} * grad_phi z_phi(s) * Q_true(s, a) ].

What is done here, and why:
- z takes the state only, z_phi(s), not (s, a): in EM the weight is an input of the policy, so it
  must be known before the action is drawn. (As I read the paper's EM section, and so does the
  third-party PyTorch re-implementation CAI23sbP/BIPARS; only the paper's abstract and
  introduction were at hand, so the form above is the paper's argument as I know it.)
- The policy sees z: `WeightedObservation` appends z_phi(s) to every observation (and to
  `terminal_observation`, which PPO bootstraps time-outs with); its value head sees it too.
- Q_true is replaced by the true advantage A_true = Q_true - V_true(s), a baseline that leaves the
  gradient unbiased (for a fixed s, pi(. | s, z_phi(s)) sums to one whatever phi is). A_true is
  GAE(gamma, gae_lambda) of the learner on the RAW rewards (`infos["raw_reward"]`, recorded step by
  step: the rollout buffer holds the shaped ones), with time-outs bootstrapped by V_true of the
  real final state, as SB3 does for the shaped ones. V_true is a critic of its own over the raw
  state, trained on the GAE returns as PPO trains its own (n_epochs passes, batch_size, the
  learner's learning rate). Its last layer starts at zero, so until a true reward is seen
  A_true = 0 exactly and phi does not move: nothing but the true reward moves it.
- The upper level runs at each rollout's end, before PPO's update on that rollout, so log pi is
  the policy that acted (on-policy): one Adam step on phi (`--bipars-lr`) with the loss
  -mean(log pi(a | s, z_phi(s)) * A_true), the gradient taken with respect to phi only (the
  policy's weights and gradients are left as they were). PPO then trains on the rollout with the
  z each step was taken with. The gamma^t factor of the exact gradient is dropped, as PPO does.
- z = 2 tanh(u) in (-2, 2), starting at 1 everywhere (last layer: zero weights, bias atanh(1/2)):
  the run starts as the given shaping, and z can switch it off (0) or turn it round (< 0), the
  paper's "ignore or transform" shaping.
- f (`--bipars-f`): `euclid` (default) is the paper's Figure 1 naive shaping,
  f(s, a) = -lambda * min_g ||s' - g||, the raw-observation Euclidean distance of the state reached
  to the nearest goal state (of `--goals`, or the raw goal states a `--reward-model` keeps), with
  lambda set as the maze preset sets it (lambda * d(s_0) = 0.5 over a few start states); `model` is
  a reward model's own shaping term (-lambda * min_k ||phi(s') - c_k||, or its potential form), so
  that z = 1 is exactly the TDRP run.

Only PPO (the paper's learner): SAC stores transitions in a replay buffer that is reshaped with the
current reward, and its z inputs would go stale there.
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from tdrp_cli.artifacts import atomic_torch_save
from tdrp_cli.envs import make_env
from tdrp_cli.errors import ModelFileError, OptionError, TdrpWarning
from tdrp_cli.goals import GoalSet, goal_distance
from tdrp_cli.policies import (
    BIPARS_FORMAT,
    BIPARS_VERSION,
    HIDDEN,
    Z_MAX,
    Z_START,
    FrozenWeight,
    ShapingWeight,
    check_bipars_state,
    mlp,
    read_bipars_state,
    weighted_space,
)
from tdrp_cli.reward.interface import FormulaShaping, Reward
from tdrp_cli.reward.presets import start_scaled_lambda
from tdrp_cli.reward.wrapper import ShapedReward
from tdrp_cli.rl.run_dir import RunDir

SHAPINGS = ("fixed", "bipars")  # fixed: the reward model's shaping as it is; bipars: learned weight
F_CHOICES = ("euclid", "model")
START_RESETS = 8  # start states that set lambda of --bipars-f euclid


@dataclass(frozen=True)
class BiparsOptions:
    f: str = "euclid"
    lr: float = 1e-3  # Adam on phi, one step a rollout

    def __post_init__(self) -> None:
        if self.f not in F_CHOICES:
            raise OptionError(f"--bipars-f {self.f!r}: expected {' or '.join(F_CHOICES)}")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise OptionError(f"--bipars-lr must be > 0 and finite, got {self.lr}")

    @classmethod
    def from_dict(cls, values: dict) -> BiparsOptions:
        return cls(**{k: v for k, v in values.items() if v is not None})

    def to_dict(self) -> dict:
        return asdict(self)


class GoalStateDistance(FormulaShaping):
    """The `Reward` behind `--bipars-f euclid`: min_g ||s - g|| over raw goal states (the naive
    shaping: every dimension counts, walls do not), with lambda * d(s_0) = 0.5 as the maze preset."""

    form = "paper"
    mode = "goal"

    def __init__(self, goal_states: np.ndarray, start_states: np.ndarray, env_spec: str, gamma: float, source: dict):
        self.goal_states = np.unique(np.asarray(goal_states, np.float32), axis=0)
        self.obs_dim = self.goal_states.shape[1]
        self.env_spec, self.gamma, self.source = env_spec, gamma, source
        self.lam = start_scaled_lambda(float(np.mean(self.distance(start_states))))

    def distance(self, obs: np.ndarray) -> np.ndarray:
        return goal_distance(np.asarray(obs, np.float32), self.goal_states).astype(np.float64)

    def describe(self) -> dict:
        return {
            "kind": "raw Euclidean distance to the nearest goal state",
            "lambda": self.lam,
            "form": self.form,
            "goal_states": len(self.goal_states),
            "env_spec": self.env_spec,
            **self.source,
        }


class WeightedShaping:
    """The lower level's reward r + z * f(s, a, s'), with f = base.shape(0, d(s), d(s')): the
    shaping term of `base`. `weights` holds z_phi of the state each env acts in, set by
    `WeightedObservation` with every observation it hands the policy."""

    def __init__(self, base: Reward, f: str):
        self.base, self.f = base, f
        self.obs_dim, self.env_spec, self.form, self.gamma = base.obs_dim, base.env_spec, base.form, base.gamma
        self.weights = np.full(1, Z_START)

    def distance(self, obs: np.ndarray) -> np.ndarray:
        return self.base.distance(obs)

    def shaping(
        self, distance_before: np.ndarray, distance_after: np.ndarray, failed: np.ndarray | None = None
    ) -> np.ndarray:
        """f of each transition, unweighted."""
        return self.base.shape(np.zeros(len(distance_after)), distance_before, distance_after, failed)

    def shape(
        self,
        rewards: np.ndarray,
        distance_before: np.ndarray,
        distance_after: np.ndarray,
        failed: np.ndarray | None = None,
    ) -> np.ndarray:
        return rewards + self.weights * self.shaping(distance_before, distance_after, failed)

    def describe(self) -> dict:
        return {"kind": "bipars", "f": self.f, "shaping": self.base.describe()}


def bipars_reward(config, reward: Reward | None) -> WeightedShaping:
    """The lower level's reward of a `--shaping bipars` run (`config`: its TrainConfig; `reward`:
    the --reward-model, or a Reward object given to `train`), checked before any file is written."""
    options = BiparsOptions.from_dict(config.bipars_options)
    if options.f == "model":
        if reward is None:
            raise OptionError("--bipars-f model: needs --reward-model (f is its shaping term)")
        if config.goals is not None:
            raise OptionError("--goals: only with --bipars-f euclid (--bipars-f model shapes with the reward model)")
        return WeightedShaping(reward, options.f)
    states, source, where = _goal_states(config, reward)
    env = make_env(config.env)
    try:
        obs_dim = env.observation_space.shape[0]
        if states.shape[1] != obs_dim:
            raise OptionError(f"{where}: {states.shape[1]}-d goal states, {config.env} gives {obs_dim}-d observations")
        starts = np.stack([env.reset(seed=k)[0] for k in range(START_RESETS)])
    finally:
        env.close()
    return WeightedShaping(GoalStateDistance(states, starts, config.env, config.learner.gamma, source), options.f)


def _goal_states(config, reward: Reward | None) -> tuple[np.ndarray, dict, object]:
    """The raw goal states of --bipars-f euclid: of --goals, or those the reward model keeps."""
    from tdrp_cli.rl.config import file_fingerprint

    if config.goals is not None and reward is not None:
        raise OptionError("--bipars-f euclid: give --goals or --reward-model (its goal states), not both")
    if config.goals is not None:
        states, where = GoalSet.load(config.goals).goal_states, config.goals
        source = {"goals_sha256": file_fingerprint(config.goals)}
    elif reward is not None:
        states, where, source = getattr(reward, "goal_states", None), config.reward_model or "the reward", {}
    else:
        raise OptionError("--shaping bipars --bipars-f euclid: needs --goals (or a --reward-model) for its goal states")
    if states is None:
        raise OptionError(f"{where}: holds no raw goal states, which --bipars-f euclid measures the distance to")
    return np.asarray(states.numpy() if isinstance(states, torch.Tensor) else states, np.float32), source, where


class WeightedObservation(VecEnvWrapper):
    """The policy's input (s, z_phi(s)) of EM: the weight of each observation appended to it (and
    to `terminal_observation`); the reward wrapper below is told the weights of the states the
    envs act in next."""

    def __init__(self, venv: ShapedReward, shaping: WeightedShaping, weight: FrozenWeight):
        super().__init__(venv, observation_space=weighted_space(venv.observation_space))
        self.shaping, self.weight = shaping, weight

    def set_weight(self, weight: FrozenWeight) -> None:
        """z_phi after an update; the current states keep the weight they were observed with."""
        self.weight = weight

    def reset(self) -> np.ndarray:
        return self._observed(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            final = infos[i].get("terminal_observation")
            if final is not None:
                final = np.asarray(final, np.float32)[None]
                infos[i]["terminal_observation"] = np.concatenate([final, self.weight(final)[:, None]], axis=1)[0]
        return self._observed(obs), rewards, dones, infos

    def _observed(self, obs: np.ndarray) -> np.ndarray:
        z = self.weight(obs)
        self.shaping.weights = z.astype(np.float64)
        return np.concatenate([np.asarray(obs, np.float32), z[:, None]], axis=1)


@dataclass
class Rollout:
    """One PPO rollout as the upper level reads it, (steps, envs) first: the raw states s_t, the
    weights z the policy saw with them, its actions (as the rollout buffer keeps them), the TRUE
    rewards, whether the episode ended at t (and by a time-out, with its real final state), and
    the raw states after the last step."""

    states: np.ndarray
    weights: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    truncated: np.ndarray
    final_states: np.ndarray
    last_states: np.ndarray


def true_advantages(rollout: Rollout, value, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE(gamma, lam) of the true rewards with the critic `value` (raw states -> (N,)); a time-out
    is bootstrapped with the value of its real final state. (advantages, returns), (steps, envs)."""
    steps, envs = rollout.rewards.shape
    values = value(rollout.states.reshape(steps * envs, -1)).reshape(steps, envs)
    following = np.concatenate([values[1:], value(rollout.last_states)[None]])
    rewards = rollout.rewards.astype(np.float64).copy()
    if rollout.truncated.any():
        rewards[rollout.truncated] += gamma * value(rollout.final_states[rollout.truncated])
    live = 1.0 - rollout.dones.astype(np.float64)
    advantages, running = np.zeros((steps, envs)), np.zeros(envs)
    for t in reversed(range(steps)):
        delta = rewards[t] + gamma * following[t] * live[t] - values[t]
        running = delta + gamma * lam * live[t] * running
        advantages[t] = running
    return advantages, advantages + values


class Bipars:
    """The upper level: z_phi and its Adam, the true critic V_true and its Adam, the update count."""

    def __init__(self, obs_dim: int, options: BiparsOptions, learner, seed: int = 0):
        self.obs_dim, self.options = obs_dim, options
        self.gamma, self.gae_lambda = learner.gamma, learner.gae_lambda
        self.epochs, self.batch_size = learner.n_epochs, learner.batch_size
        with torch.random.fork_rng():  # the same first weights for a seed, SB3's own seeding untouched
            torch.manual_seed(seed)
            self.weight = ShapingWeight(obs_dim)
            self.critic = mlp(obs_dim)
        self.weight_optimizer = torch.optim.Adam(self.weight.parameters(), lr=options.lr)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=learner.learning_rate)
        self.updates = 0

    def frozen(self) -> FrozenWeight:
        return FrozenWeight(self.weight)

    def observed(self, env: ShapedReward, shaping: WeightedShaping) -> WeightedObservation:
        """The env a BiPaRS policy acts in: (s, z_phi(s)) observed, r + z f rewarded."""
        return WeightedObservation(env, shaping, self.frozen())

    def values(self, states: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.critic(torch.as_tensor(states, dtype=torch.float32)).squeeze(-1).double().numpy()

    def weight_gradient(self, policy, states: torch.Tensor, actions: torch.Tensor, advantages: torch.Tensor):
        """The loss -mean(log pi(a | s, z_phi(s)) * A_true) and its gradient with respect to phi
        alone: the policy is a fixed function here (its weights get no gradient)."""
        z = self.weight(states)
        if isinstance(policy.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        log_prob = policy.get_distribution(torch.cat([states, z[:, None]], dim=1)).log_prob(actions)
        loss = -(log_prob * advantages).mean()
        return loss, torch.autograd.grad(loss, list(self.weight.parameters()))

    def update(self, policy, rollout: Rollout) -> dict[str, float]:
        """One upper-level step on a rollout (its TRUE rewards), then the true critic's fit; undone,
        with a warning, if a weight becomes non-finite. The figures to log."""
        before = copy.deepcopy(self.state())
        advantages, returns = true_advantages(rollout, self.values, self.gamma, self.gae_lambda)
        states = torch.as_tensor(rollout.states.reshape(-1, self.obs_dim), dtype=torch.float32)
        actions = torch.as_tensor(rollout.actions.reshape(len(states), -1), dtype=torch.float32)
        loss, grads = self.weight_gradient(policy, states, actions, torch.as_tensor(advantages.ravel()).float())
        self.weight_optimizer.zero_grad()
        for parameter, grad in zip(self.weight.parameters(), grads, strict=True):
            parameter.grad = grad
        self.weight_optimizer.step()
        critic_loss = self._fit_critic(states, torch.as_tensor(returns.ravel()).float())
        grad_norm = float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads)))
        finite = [*self.weight.parameters(), *self.critic.parameters()]
        if not all(bool(torch.isfinite(p).all()) for p in finite):
            self.load_state(before)
            warnings.warn(
                f"BiPaRS update {self.updates + 1} made z_phi or V_true non-finite; it is undone",
                TdrpWarning,
                stacklevel=2,
            )
        else:
            self.updates += 1
        z = rollout.weights.astype(np.float64)
        return {
            "z_mean": float(z.mean()),
            "z_std": float(z.std()),
            "upper_loss": float(loss.detach()),
            "grad_norm": grad_norm,
            "true_value_loss": critic_loss,
            "true_advantage_abs": float(np.abs(advantages).mean()),
            "updates": self.updates,
        }

    def _fit_critic(self, states: torch.Tensor, returns: torch.Tensor) -> float:
        """V_true on the rollout's GAE returns, as PPO fits its own value: epochs of minibatches."""
        generator = torch.Generator().manual_seed(self.updates)
        loss = torch.zeros(())
        for _ in range(self.epochs):
            for batch in torch.randperm(len(states), generator=generator).split(self.batch_size):
                loss = ((self.critic(states[batch]).squeeze(-1) - returns[batch]) ** 2).mean()
                self.critic_optimizer.zero_grad()
                loss.backward()
                self.critic_optimizer.step()
        return float(loss.detach())

    def state(self) -> dict:
        """What a checkpoint keeps of the upper level: tensors and plain data, no pickled objects."""
        return {
            "format": BIPARS_FORMAT,
            "version": BIPARS_VERSION,
            "obs_dim": self.obs_dim,
            "hidden": list(HIDDEN),
            "z_max": Z_MAX,
            "updates": self.updates,
            "weight": self.weight.state_dict(),
            "weight_optimizer": self.weight_optimizer.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }

    def load_state(self, payload: dict, path: Path | None = None) -> None:
        where = f"{path}: " if path is not None else ""
        check_bipars_state(payload, self.obs_dim, path)
        try:
            self.weight.load_state_dict(payload["weight"])
            self.weight_optimizer.load_state_dict(payload["weight_optimizer"])
            self.critic.load_state_dict(payload["critic"])
            self.critic_optimizer.load_state_dict(payload["critic_optimizer"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise ModelFileError(f"{where}not a readable BiPaRS state ({str(exc).splitlines()[0][:120]})") from None
        self.updates = int(payload.get("updates", 0))

    def save(self, path: Path) -> None:
        atomic_torch_save(self.state(), path)

    def load(self, path: Path) -> None:
        self.load_state(read_bipars_state(path), path)

    def resume(self, run: RunDir, timesteps: int, env: WeightedObservation) -> None:
        """z_phi, V_true and their optimisers as the checkpoint at `timesteps` left them."""
        path = run.bipars_state(timesteps)
        if not path.is_file():
            raise OptionError(f"{run.checkpoint(timesteps)}: no BiPaRS state beside it ({path.name}) to resume from")
        self.load(path)
        env.set_weight(self.frozen())


class BiparsCallback(BaseCallback):
    """Records each PPO step's TRUE rewards, and at each rollout's end (before PPO's update on it)
    makes the upper-level step on them; logs bipars/* per rollout; the final state to `bipars.pt`."""

    def __init__(self, bipars: Bipars, env: WeightedObservation, run: RunDir | None = None):
        super().__init__()
        self.bipars, self.env, self.run = bipars, env, run
        self.rollout: Rollout | None = None  # the last one, as the upper level read it
        self.stats: dict[str, float] = {}
        self._steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def _on_rollout_start(self) -> None:
        self._steps = []

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], np.asarray(self.locals["dones"], bool)
        raw = np.array([info["raw_reward"] for info in infos], np.float64)
        truncated = np.zeros(len(infos), bool)
        final = np.zeros((len(infos), self.bipars.obs_dim), np.float32)
        for i in np.flatnonzero(dones):
            if infos[i].get("TimeLimit.truncated", False) and infos[i].get("terminal_observation") is not None:
                truncated[i] = True
                final[i] = infos[i]["terminal_observation"][:-1]
        self._steps.append((raw, dones.copy(), truncated, final))
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        rewards, dones, truncated, final = (np.stack(column) for column in zip(*self._steps, strict=True))
        self.rollout = Rollout(
            states=buffer.observations[..., :-1].copy(),
            weights=buffer.observations[..., -1].copy(),
            actions=buffer.actions.copy(),
            rewards=rewards,
            dones=dones,
            truncated=truncated,
            final_states=final,
            last_states=np.asarray(self.locals["new_obs"], np.float32)[:, :-1],
        )
        self.stats = self.bipars.update(self.model.policy, self.rollout)
        self.env.set_weight(self.bipars.frozen())
        for key, value in self.stats.items():
            self.logger.record(f"bipars/{key}", value)

    def _on_training_end(self) -> None:
        if self.run is not None:
            self.bipars.save(self.run.bipars)
