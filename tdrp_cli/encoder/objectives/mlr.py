"""`--method mlr`: mask-based latent reconstruction (MLR, Yu et al. 2022) over windows of states, a baseline.

MLR masks space-time cubes of an agent's image stacks and asks a small transformer to predict,
from the masked stack's latents, the latents a momentum encoder gives the unmasked images. Here
the stack is a window of WINDOW consecutive states of one episode:

- masking: MASK_RATIO of each window's entries (one state's value in one dimension), chosen at
  random per window, are set to the training mean (zero once normalised). MLR's cubes cover part
  of each frame, so every frame keeps some of its pixels; masking entries is that for a state
  vector, which has no neighbourhood in space for a cube to cover: a masked entry is told by the
  state's other entries and by its neighbours in the window. Masking whole states instead
  (MASKING = "states", a time-only cube) leaves half of phi's inputs constant and was measured
  on maze:medium (3 epochs, seeds 0-2, entries vs whole states): ground-truth Spearman to the
  goal 0.87 vs 0.90 with a seed-to-seed spread of 0.75-0.95, ||phi_i - phi_j|| vs |i - j|
  Spearman 0.93 vs 0.91, descent 0.48 on every seed vs 0.14 on one: no difference beyond the
  seeds' spread.
- window: WINDOW = 16, windows never cross an episode's end. An episode shorter than the window
  gives one shorter window (padded, the padding ignored by attention and loss), so short
  episodes neither fail the fit nor drop out of it (maze:medium has 8 of 200). Measured on
  maze:medium (3 epochs, whole states masked, seed 0): K = 8 did worse (0.86 to the goal, 0.95
  with 16), K = 32 no better (0.91) at twice the cost.
- tokens: phi(masked state), projected to the transformer's width, plus a learned positional
  embedding; and, as MLR has, action tokens beside them where the data has actions
  (`EpisodeStates.actions`, which `from_dataset` fills for `fit-encoder`). For a window
  s_t..s_{t+K-1} they are the K-1 actions a_t..a_{t+K-2} taken between its states, each embedded
  by a Linear to the width plus a learned positional embedding of its own (a separate table, so
  it also tells an action token from a state token), interleaved s_t, a_t, s_{t+1}, ...,
  a_{t+K-2}, s_{t+K-1}: 2K-1 tokens. a_{t+K-1}, the last state's action, leads out of the window
  and is left out; an action is a token only where the state after it is in the window, so the
  zero row of an episode's final state (no action was taken there) never is one, nor is an
  action past a short episode's end. Actions are never masked (MLR masks observations only: the
  mask covers the state entries alone) and never scored (the loss reads the state tokens'
  outputs). Without actions (online training, hand-built data) the tokens are the states alone,
  as before. Measured on maze:medium (`fit-encoder --method mlr`, defaults, ONE seed, 0;
  `eval-encoder --env maze:medium`), with actions vs states only: ground-truth Spearman to the
  goal 0.72 vs 0.81 (still 0.71 vs 0.81), descent 0.48 vs 0.48, goal-set descent 0.48 vs 0.48,
  ||phi_i - phi_j|| vs |i - j| 0.90 vs 0.92; validation loss 0.0061 vs 0.0073. The drop to the
  goal lies inside the seed-to-seed spread measured above (0.75-0.95, seeds 0-2, 3 epochs), so
  one seed shows no difference either way. The fit took 108 s vs 62 s on one thread of a busy
  machine (2K-1 tokens, not K).
- decoder: a pre-norm transformer of LAYERS layers, HEADS heads, width WIDTH_PER_DIM * dim
  (rounded up to a multiple of HEADS), GELU feed-forward of twice the width, no dropout; its
  output goes back to phi's dimension.
- loss: 1 - cos between the prediction head's q(g(output)) and the target ḡ(f̄(s)) of the
  unmasked state, at every valid position of the window as MLR does (its official code scores
  masked and visible positions alike), averaged over the window; an item is a window.
- target: f̄ and ḡ, copies of phi and of the projection g updated after every gradient step by
  an exponential moving average with TAU = 0.99 (they take no gradient).
- learning rate: the registry has none per method, so `--lr` (1e-3 for every method) applies.
  The paper's 1e-4 (Table 4, `--lr 1e-4`) did worse on maze:medium in the same steps (3 epochs,
  whole states masked, seed 0: 0.94 vs 0.95 to the goal, pairs 0.85 vs 0.93, goal-set descent 0
  vs 0.49).

The transformer, the projections, the prediction head and the momentum copies live only here;
the saved encoder is phi alone, in the paper's file format. An epoch is ceil(windows / batch)
steps of windows drawn uniformly among every window start of the data.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tdrp_cli.encoder.episodes import EpisodeStates, Windows, uniform_batches
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import DatasetError

if TYPE_CHECKING:
    from tdrp_cli.encoder.fit import FitConfig

WINDOW = 16  # states per window (K in MLR)
MASK_RATIO = 0.5  # of each window's entries (Table 4 of the paper)
MASKING = "entries"  # what is masked: single entries (a state's value in one dimension) or "states" whole
TAU = 0.99  # momentum of the target encoder and projection
LAYERS = 2
HEADS = 4
WIDTH_PER_DIM = 2  # the transformer's width, in multiples of phi's dimension
VALIDATION_BATCHES = 4


def _interleave(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """(B, K, ...) and (B, K-1, ...) -> (B, 2K-1, ...): s_0, a_0, s_1, ..., a_{K-2}, s_{K-1}."""
    pairs = torch.stack([states[:, :-1], actions], dim=2).flatten(1, 2)
    return torch.cat([pairs, states[:, -1:]], dim=1)


def _mlp(dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))


class MlrObjective:
    """Latent reconstruction of masked windows; an epoch is ceil(windows / batch) steps."""

    def __init__(
        self, encoder: Encoder, batch: int, train: EpisodeStates, window: int = WINDOW, masking: str = MASKING
    ):
        if masking not in ("entries", "states"):
            raise ValueError(f"masking must be 'entries' or 'states', not {masking!r}")
        dim = encoder.config.out_dim
        width = HEADS * -(-WIDTH_PER_DIM * dim // HEADS)
        self.encoder, self.batch, self.window, self.masking = encoder, batch, window, masking
        self.embed = nn.Linear(dim, width)
        self.position = nn.Parameter(torch.randn(1, window, width) * 0.02)
        layer = nn.TransformerEncoderLayer(
            width, HEADS, 2 * width, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, LAYERS, norm=nn.LayerNorm(width), enable_nested_tensor=False)
        self.unembed = nn.Linear(width, dim)
        self.project, self.predict = _mlp(dim, width), _mlp(dim, width)  # g and q
        self.target_encoder = copy.deepcopy(encoder).requires_grad_(False)  # f̄
        self.target_project = copy.deepcopy(self.project).requires_grad_(False)  # ḡ
        # action tokens, when the data has actions (made last: the rest is initialised as without)
        self.action_dim = 0 if train.actions is None else int(train.actions.shape[1])
        self.action_embed = nn.Linear(self.action_dim, width) if self.action_dim else None
        self.action_position = nn.Parameter(torch.randn(1, window - 1, width) * 0.02) if self.action_dim else None
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        if len(train) == 0:
            raise DatasetError("--method mlr needs at least one episode")
        self.states = torch.from_numpy(train.states)
        self.actions = self._actions(train)
        self.windows = Windows(train, self.window)

    def _actions(self, data: EpisodeStates) -> torch.Tensor | None:
        """`data`'s actions if this objective has action tokens and `data` has actions, else None
        (states only)."""
        if not self.action_dim or data.actions is None:
            return None
        if data.actions.shape[1] != self.action_dim:
            raise DatasetError(f"--method mlr: {data.actions.shape[1]} action values, expected {self.action_dim}")
        return torch.from_numpy(data.actions)

    def parameters(self) -> list[nn.Parameter]:
        modules = (self.embed, self.transformer, self.unembed, self.project, self.predict)
        weights = [self.position, *(p for m in modules for p in m.parameters())]
        if self.action_embed is not None and self.action_position is not None:
            weights += [self.action_position, *self.action_embed.parameters()]
        return weights

    def _mask(self, valid: torch.Tensor, rng: np.random.Generator, obs_dim: int) -> torch.Tensor:
        """(B, window, obs_dim) True where an entry is masked: MASK_RATIO of each window's entries
        (or of its states, masked whole), at least one masked and one seen when there are two."""
        units = obs_dim if self.masking == "entries" else 1
        batch, window = valid.shape
        inside = valid[..., None].expand(-1, -1, units).reshape(batch, window * units)
        keys = torch.from_numpy(rng.random((batch, window * units)))
        keys[~inside] = 2.0  # padding sorts last and is never masked
        rank = keys.argsort(dim=1).argsort(dim=1)
        count = inside.sum(dim=1, keepdim=True)
        masked = torch.clamp(torch.round(MASK_RATIO * count), min=1).minimum(count - 1)
        return (rank < masked).view(batch, window, units).expand(-1, -1, obs_dim)

    def tokens(
        self, phi: torch.Tensor, rows: torch.Tensor, valid: torch.Tensor, actions: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, width) the transformer's input and (B, T) which tokens hold something: the
        state tokens embed(phi) + position, and with `actions` the action tokens interleaved,
        s_t, a_t, s_{t+1}, ..., a_{t+K-2}, s_{t+K-1} (T = 2K - 1). Action a_{t+p} is a token
        only where s_{t+p+1} is in the window, so the zero row of an episode's final state never is."""
        k = rows.shape[1]
        tokens = self.embed(phi) + self.position[:, :k]
        if actions is None or self.action_embed is None or self.action_position is None:
            return tokens, valid
        moves = self.action_embed(actions[rows[:, :-1]]) + self.action_position[:, : k - 1]
        return _interleave(tokens, moves), _interleave(valid, valid[:, 1:])

    def loss_sum(
        self,
        model: nn.Module,
        states: torch.Tensor,
        rows: torch.Tensor,
        valid: torch.Tensor,
        rng: np.random.Generator,
        actions: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """1 - cos(prediction, target) averaged over each window's states, summed over the windows
        `rows` of `states` (from `Windows.rows`); with `actions`, action tokens beside the states
        (never masked, never scored)."""
        obs = states[rows]  # (B, K, obs_dim)
        mask = self._mask(valid, rng, obs.shape[-1])
        masked = torch.where(mask, self.encoder.obs_mean, obs)  # the mean: zero once normalised
        batch, k, obs_dim = obs.shape
        tokens, present = self.tokens(model(masked.reshape(-1, obs_dim)).view(batch, k, -1), rows, valid, actions)
        decoded = self.transformer(tokens, src_key_padding_mask=~present)
        if decoded.shape[1] > k:  # interleaved: the state tokens are the even ones
            decoded = decoded[:, ::2]
        prediction = self.predict(self.project(self.unembed(decoded)))
        with torch.no_grad():
            target = self.target_project(self.target_encoder(obs.reshape(-1, obs_dim))).view(batch, k, -1)
        loss = (1.0 - F.cosine_similarity(prediction, target, dim=-1)) * valid
        return (loss.sum(dim=1) / valid.sum(dim=1)).sum()

    @torch.no_grad()
    def update_target(self) -> None:
        """f̄ <- TAU f̄ + (1 - TAU) phi and ḡ likewise, after a gradient step."""
        for online, target in ((self.encoder, self.target_encoder), (self.project, self.target_project)):
            for p, t in zip(online.parameters(), target.parameters(), strict=True):
                t.lerp_(p, 1.0 - TAU)

    def epoch(
        self, model: nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        for index in uniform_batches(len(self.windows), self.batch, rng, same_length):
            yield self.loss_sum(model, self.states, *self.windows.rows(index), rng, self.actions), self.batch
            self.update_target()  # resumed after the Trainer's optimiser step

    @torch.no_grad()
    def validation(self, encoder: nn.Module, val: EpisodeStates) -> float:
        """Mean loss on a fixed sample of held-out windows (VALIDATION_BATCHES batches)."""
        windows, states, actions = Windows(val, self.window), torch.from_numpy(val.states), self._actions(val)
        rng = np.random.default_rng(0)
        total = 0.0
        for _ in range(VALIDATION_BATCHES):
            index = torch.from_numpy(rng.integers(len(windows), size=self.batch))
            total += float(self.loss_sum(encoder, states, *windows.rows(index), rng, actions)) / self.batch
        return total / VALIDATION_BATCHES


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> MlrObjective:
    return MlrObjective(encoder, config.batch, train)
