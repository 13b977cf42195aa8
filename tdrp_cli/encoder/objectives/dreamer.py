"""`--method dreamer`: the observation embedding of a DreamerV3-style world model (Hafner et al. 2023), a baseline.

phi must be a function of the current observation alone. SAC here reshapes every replayed
transition, per sampled batch, from the stored observation (no history is stored), and the reward
wrapper, `shape --explain`, `eval-encoder` and online training all call phi(s) on single states. So
the world model's recurrent state cannot be part of phi: phi is the world model's observation
encoder e(o), and the recurrent state-space model (RSSM) that trains it lives only here.

- phi = e(o): the project's `Encoder` (its MLP, output `--dim`, the embedding size), so the saved
  file is the paper's format and every downstream command takes it unchanged. The posterior's
  class probabilities q(z | h_0 = 0, e(o)), the other observation-only candidate, are not an
  `Encoder`: a softmax per group of classes (and DreamerV3's LayerNorm in the head) is no
  element-wise activation of its MLP, so that variant would need another file format.
- inputs: DreamerV3 feeds symlog(o) to its encoder so that inputs of any scale stay bounded. The
  `Encoder` z-scores its input with the training data's mean and std (saved in the file and
  applied by every reader, numpy inference too); it cannot also apply symlog without changing the
  file format, and on a fixed dataset the z-score already does symlog's job. So e(o) reads
  the z-scored observation x, and the decoder's target is symlog(x) (DreamerV3's symlog squared
  error, here on the z-scored observation: near x for |x| < 1, tails compressed).
- RSSM: h_0 = 0 at a window's first state, then h_t = GRU(h_{t-1}, in([z_{t-1}, a_{t-1}])) (a plain
  GRU cell of DETERMINISTIC units, not DreamerV3's LayerNorm GRU); prior p(z_t | h_t); posterior
  q(z_t | h_t, e(o_t)); z_t is GROUPS categoricals of CLASSES classes, each a one-hot sample
  with straight-through gradients, prior and posterior mixed with UNIMIX uniform; decoder
  d(h_t, z_t) -> symlog(x_t). in, the prior and the posterior have one Linear + LayerNorm + SiLU
  layer of HIDDEN units, the decoder two.
- actions: the dynamics are conditioned on the previous action, as DreamerV3's are, where the
  data has actions (`EpisodeStates.actions`, which `from_dataset` fills for `fit-encoder`): step
  t > 0 of a window feeds the GRU [z_{t-1}, a_{t-1}], a_{t-1} the logged action taken in the
  window's previous state, as logged (no scaling). The window's first step has a zero previous
  action, as DreamerV3 at an episode's start; with h_0 = 0 kept as before, that step runs no GRU
  step, so the zero is never read. a_{t-1} is read only where s_t is in the window, so the zero
  row of an episode's final state (no action was taken there) never is. Without actions
  (online training, hand-built data) the GRU's input is in(z_{t-1}) alone, as before (a model
  built with actions and later given none gets zero actions). Measured on maze:medium
  (`fit-encoder --method dreamer`, defaults, ONE seed, 0; `eval-encoder --env maze:medium`),
  with actions vs without: ground-truth Spearman still 0.94 vs 0.95, to the goal 0.93 vs 0.92,
  descent 0.49 vs 0.48, goal-set descent 0.49 vs 0.49, ||phi_i - phi_j|| vs |i - j| 0.92 vs 0.93;
  validation loss 0.755 vs 0.777. No difference in phi a single seed can tell; the world model's
  loss is a little lower with actions. The fit took 90 s vs 141 s on one thread of a busy
  machine: the gap is the other jobs' load, the only added work being a GRU input 2 wider.
- no rewards: there is no reward or continue head.
- loss per step: RECONSTRUCTION * ||d - symlog(x)||^2 + DYNAMICS * max(FREE_NATS, KL[sg(q) || p])
  + REPRESENTATION * max(FREE_NATS, KL[q || sg(p)]) (KL balancing with free bits), averaged over
  every valid step of the batch: an item is one step.
- sequences: windows of SEQUENCE consecutive states inside one episode; an episode shorter than
  that gives one shorter window (padded at the end; the padding comes after every valid step, so
  it changes none of them, and the loss ignores it). A gradient step takes `--batch` windows drawn
  uniformly among every window start; an epoch is as many steps as visit about every training
  state once, ceil(states / (batch * SEQUENCE)).
- optimiser: `Trainer`'s Adam, shared by every method (`--lr`, eps 1e-8, no gradient clipping),
  not DreamerV3's eps 1e-5 and clipping at 100, which the objective cannot set.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from tdrp_cli.encoder.episodes import EpisodeStates, Windows
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import DatasetError

if TYPE_CHECKING:
    from tdrp_cli.encoder.fit import FitConfig

SEQUENCE = 64  # states per window (batch length, the paper's Table 4)
GROUPS, CLASSES = 8, 8  # the stochastic state z: GROUPS categoricals of CLASSES classes
DETERMINISTIC = 128  # the GRU's state h
HIDDEN = 128  # units of every head's hidden layers
UNIMIX = 0.01  # of the uniform distribution mixed into prior and posterior
FREE_NATS = 1.0  # free bits, on each step's KL summed over the groups
RECONSTRUCTION, DYNAMICS, REPRESENTATION = 1.0, 0.5, 0.1  # loss scales
VALIDATION_BATCHES = 4


def symlog(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.log1p(x.abs())


def _block(width: int, out: int) -> list[nn.Module]:
    return [nn.Linear(width, out), nn.LayerNorm(out), nn.SiLU()]


def head(width: int, out: int, layers: int = 1) -> nn.Sequential:
    """`layers` Linear + LayerNorm + SiLU blocks of HIDDEN units, then a Linear to `out`."""
    blocks = [m for i in range(layers) for m in _block(width if i == 0 else HIDDEN, HIDDEN)]
    return nn.Sequential(*blocks, nn.Linear(HIDDEN if layers else width, out))


class Categorical:
    """GROUPS categoricals, (..., GROUPS, CLASSES) probabilities."""

    def __init__(self, probs: torch.Tensor):
        self.probs = probs
        self.log_probs = probs.log()

    @classmethod
    def from_logits(cls, logits: torch.Tensor) -> Categorical:
        """The softmax of each group's logits, mixed with UNIMIX uniform."""
        probs = torch.softmax(logits.unflatten(-1, (GROUPS, CLASSES)), dim=-1)
        return cls((1.0 - UNIMIX) * probs + UNIMIX / CLASSES)

    def sample(self, gumbel: torch.Tensor) -> torch.Tensor:
        """A one-hot sample per group (Gumbel-max with the given noise), flattened, with
        straight-through gradients to the probabilities."""
        choice = (self.log_probs.detach() + gumbel).argmax(dim=-1)
        one_hot = nn.functional.one_hot(choice, CLASSES).to(self.probs.dtype)
        return (one_hot + self.probs - self.probs.detach()).flatten(-2)

    def detach(self) -> Categorical:
        return Categorical(self.probs.detach())


def kl(q: Categorical, p: Categorical) -> torch.Tensor:
    """KL[q || p] summed over the groups."""
    return (q.probs * (q.log_probs - p.log_probs)).sum(dim=(-2, -1))


class DreamerObjective:
    """An RSSM world model over windows of states whose observation encoder is phi."""

    def __init__(self, encoder: Encoder, batch: int, train: EpisodeStates, length: int = SEQUENCE):
        config = encoder.config
        stoch = GROUPS * CLASSES
        self.batch, self.length = batch, length
        self.action_dim = 0 if train.actions is None else int(train.actions.shape[1])  # 0: no actions
        self.dynamics_in = nn.Sequential(*_block(stoch + self.action_dim, HIDDEN))  # [z_{t-1}, a_{t-1}] -> the GRU
        self.gru = nn.GRUCell(HIDDEN, DETERMINISTIC)
        self.prior = head(DETERMINISTIC, stoch)
        self.posterior = head(DETERMINISTIC + config.out_dim, stoch)
        self.decoder = head(DETERMINISTIC + stoch, config.obs_dim, layers=2)
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        if len(train) == 0:
            raise DatasetError("--method dreamer needs at least one episode")
        self.states = torch.from_numpy(train.states)
        self.actions = self._actions(train)
        self.windows = Windows(train, self.length, trim=True)
        self.steps = max(1, int(np.ceil(len(train.states) / (self.batch * self.length))))

    def _actions(self, data: EpisodeStates) -> torch.Tensor | None:
        """`data`'s actions if the dynamics take actions and `data` has them, else None (the GRU
        is then given zero actions, or none if it was built without)."""
        if not self.action_dim or data.actions is None:
            return None
        if data.actions.shape[1] != self.action_dim:
            raise DatasetError(f"--method dreamer: {data.actions.shape[1]} action values, expected {self.action_dim}")
        return torch.from_numpy(data.actions)

    def previous_actions(self, rows: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
        """(B, L, action_dim) a_{t-1} at every step of the windows `rows`: zeros at the window's
        first step (as DreamerV3 at an episode's start) and everywhere when `actions` is None.
        Row rows[:, t-1] of a valid step t has a successor in its episode, so the zero row of an
        episode's final state is never read as an action."""
        previous = torch.zeros(*rows.shape, self.action_dim)
        if actions is not None and rows.shape[1] > 1:
            previous[:, 1:] = actions[rows[:, :-1]]
        return previous

    def modules(self) -> tuple[nn.Module, ...]:
        return (self.dynamics_in, self.gru, self.prior, self.posterior, self.decoder)

    def parameters(self) -> list[nn.Parameter]:
        return [p for m in self.modules() for p in m.parameters()]

    def terms(
        self,
        model: Encoder,
        states: torch.Tensor,
        rows: torch.Tensor,
        rng: np.random.Generator,
        actions: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """(B, L) reconstruction error and the two KLs of every step of the windows `rows`, the
        dynamics conditioned on `actions` (rows aligned with `states`) where given."""
        obs = states[rows]  # (B, L, obs_dim)
        previous = self.previous_actions(rows, actions)  # (B, L, 0) for a model built without actions
        batch, length, _ = obs.shape
        x = model.normalise(obs)  # phi's own z-score of the observations
        embed = model.net(x)  # e(o_t) = phi(o_t)
        gumbel = -np.log(-np.log(rng.random((length, batch, GROUPS, CLASSES), dtype=np.float32) + 1e-20) + 1e-20)
        gumbel = torch.from_numpy(gumbel)
        h = obs.new_zeros(batch, DETERMINISTIC)
        hs, zs, posteriors = [], [], []
        for t in range(length):
            if t > 0:  # h_0 = 0, the state a window starts from
                h = self.gru(self.dynamics_in(torch.cat([zs[-1], previous[:, t]], dim=-1)), h)
            q = Categorical.from_logits(self.posterior(torch.cat([h, embed[:, t]], dim=-1)))
            hs.append(h)
            zs.append(q.sample(gumbel[t]))
            posteriors.append(q.probs)
        h_all, z_all = torch.stack(hs, dim=1), torch.stack(zs, dim=1)
        q, p = Categorical(torch.stack(posteriors, dim=1)), Categorical.from_logits(self.prior(h_all))
        reconstruction = (self.decoder(torch.cat([h_all, z_all], dim=-1)) - symlog(x)).square().sum(dim=-1)
        return {"reconstruction": reconstruction, "dynamics": kl(q.detach(), p), "representation": kl(q, p.detach())}

    @staticmethod
    def loss(terms: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, L) DreamerV3's loss of every step: scaled reconstruction and free-bits KLs."""
        return (
            RECONSTRUCTION * terms["reconstruction"]
            + DYNAMICS * torch.clamp(terms["dynamics"], min=FREE_NATS)
            + REPRESENTATION * torch.clamp(terms["representation"], min=FREE_NATS)
        )

    def epoch(
        self, model: Encoder, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        for _ in range(same_length(self.steps)):
            index = torch.from_numpy(rng.integers(len(self.windows), size=self.batch))
            rows, valid = self.windows.rows(index)
            yield (self.loss(self.terms(model, self.states, rows, rng, self.actions)) * valid).sum(), int(valid.sum())

    @torch.no_grad()
    def parts(self, encoder: Encoder, val: EpisodeStates) -> dict[str, float]:
        """Mean loss and terms per step on a fixed sample of `val`'s windows (VALIDATION_BATCHES
        batches, fixed sampling noise): comparable across epochs."""
        windows, states, actions = (
            Windows(val, self.length, trim=True),
            torch.from_numpy(val.states),
            self._actions(val),
        )
        rng = np.random.default_rng(0)
        sums: dict[str, float] = {}
        count = 0
        for _ in range(VALIDATION_BATCHES):
            rows, valid = windows.rows(torch.from_numpy(rng.integers(len(windows), size=self.batch)))
            terms = self.terms(encoder, states, rows, rng, actions)
            for name, value in {**terms, "loss": self.loss(terms)}.items():
                sums[name] = sums.get(name, 0.0) + float((value * valid).sum())
            count += int(valid.sum())
        return {name: total / count for name, total in sums.items()}

    def validation(self, encoder: Encoder, val: EpisodeStates) -> float:
        return self.parts(encoder, val)["loss"]


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> DreamerObjective:
    return DreamerObjective(encoder, config.batch, train)
