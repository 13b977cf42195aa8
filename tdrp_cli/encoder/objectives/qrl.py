"""`--method qrl`: a distance that counts the shortest way to the goal, stitched across episodes.

The paper's loss only relates states at most 2*step apart inside one episode. Within `step` it
pulls every pair together, so the distance is flat near the goal; beyond 2*step it says nothing,
so states on the two sides of a wall may stay close. Here, after quasimetric RL (Wang et al.
2023), distances are pushed up as far as the transitions allow: the largest distance for which
no logged transition is "longer" than its number of steps is the shortest-path distance in the
data. Three constraints, each with its own Lagrange multiplier (dual ascent, as in QRL):

- transitions: d(s_t, s_{t+k}) <= k / step for 1 <= k <= step (the unit is `step` transitions,
  so the scale matches the paper's margin of 1);
- goal equivalence: the final states of successful episodes are one absorbing goal, d = 0
  between any two of them. This ties every successful episode to the same point, which stops
  the push from tearing episodes apart from one another;
- transition-scale smoothness: a random perturbation of a state, per dimension the size of one
  logged transition, is at most one transition away. It stitches episodes that pass close
  to each other, and makes the distance ignore dimensions that change at random (distractors).

The constraints keep a slack (SLACK), so distances run above the step count by a near-constant
factor (about 1.2x on maze:medium after 200 epochs): the shape is right, the scale is loose, and
shaping presets scale lambda by the start's distance anyway.

What is pushed up is the distance from every state to the goal (a random successful final
state), through a saturating transform (so failed episodes cannot drift to infinity). The metric
is Euclidean, not a quasimetric, so the encoder file is the same as the paper's and shaping uses
it unchanged: r' = R - lambda * min_k ||phi(s) - c_k||.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from tdrp_cli.encoder.episodes import EpisodeStates
from tdrp_cli.errors import DatasetError

if TYPE_CHECKING:
    from tdrp_cli.encoder.fit import FitConfig
    from tdrp_cli.encoder.model import Encoder

SLACK = 0.01  # mean squared violation each constraint may keep (QRL's epsilon)
DUAL_LR = 1e-2
CONSTRAINTS = ("transition", "goal", "smooth")


class QrlObjective:
    """Sampled batches of the Lagrangian; `losses` yields one per gradient step of an epoch."""

    def __init__(self, step: int, batch: int, train: EpisodeStates, world: int = 1):
        self.step, self.batch, self.world = step, batch, world
        self.raw_multipliers = torch.zeros(len(CONSTRAINTS), requires_grad=True)
        self.dual = torch.optim.Adam([self.raw_multipliers], lr=DUAL_LR)
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        self.states = torch.from_numpy(train.states)
        self.owner_end = train.episode_end()
        self.anchors = train.transition_starts()
        success = train.success if train.success is not None else np.zeros(len(train.sizes), bool)
        self.goals = (train.starts + train.sizes - 1)[success]
        if len(self.goals) == 0:
            raise DatasetError("--method qrl needs successful episodes: their final states are the goal")
        if len(self.anchors) == 0:
            raise DatasetError("--method qrl needs episodes of at least one transition")
        self.move_scale = train.transition_scale(self.anchors)
        self.saturation = 2.0 * float(train.sizes.max()) / self.step  # twice the longest episode

    def updates_per_epoch(self) -> int:
        return max(1, int(np.ceil(len(self.anchors) / self.batch)))

    def _sample(self, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        n, g = self.batch, max(1, self.batch // 4)
        i = rng.choice(self.anchors, n)
        j = np.minimum(i + rng.integers(1, self.step + 1, n), self.owner_end[i] - 1)
        x = rng.integers(len(self.states), size=n)
        goal_a, goal_b = rng.choice(self.goals, g), rng.choice(self.goals, g)
        noise = torch.from_numpy(rng.standard_normal((n, self.states.shape[1]), dtype=np.float32))
        perturbed = self.states[x] + noise * self.move_scale
        index = torch.from_numpy(np.concatenate([i, j, x, goal_a, goal_b]))
        return torch.cat([self.states[index], perturbed]), torch.from_numpy((j - i) / self.step).float()

    def lagrangian(self, model: torch.nn.Module, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss to minimise, per-constraint mean squared violation) of one sampled batch."""
        n, g = self.batch, max(1, self.batch // 4)
        inputs, bound = self._sample(rng)
        z_i, z_j, z_x, z_ga, z_gb, z_p = model(inputs).split([n, n, n, g, g, n])
        violation = torch.stack(
            [
                F.relu((z_i - z_j).norm(dim=1) - bound).square().mean(),
                (z_ga - z_gb).norm(dim=1).square().mean(),
                F.relu((z_x - z_p).norm(dim=1) - 1.0 / self.step).square().mean(),
            ]
        )
        to_goal = (z_x[:g] - z_ga).norm(dim=1)
        push = F.softplus(self.saturation - to_goal).mean()  # ~ -distance until it saturates
        multipliers = F.softplus(self.raw_multipliers).detach()
        return push + (multipliers * violation).sum(), violation.detach()

    def dual_step(self, violation: torch.Tensor) -> None:
        """Raise a multiplier while its constraint is violated by more than SLACK."""
        if self.world > 1:
            violation = violation.clone()
            dist.all_reduce(violation)
            violation /= self.world
        loss = -(F.softplus(self.raw_multipliers) * (violation - SLACK)).sum()
        self.dual.zero_grad(set_to_none=True)
        loss.backward()
        self.dual.step()

    def losses(self, model: torch.nn.Module, rng: np.random.Generator, updates: int) -> Iterator[torch.Tensor]:
        for _ in range(updates):
            loss, violation = self.lagrangian(model, rng)
            yield loss
            self.dual_step(violation)

    @torch.no_grad()
    def validation(self, model: torch.nn.Module, val: EpisodeStates) -> float:
        """The Lagrangian on held-out episodes (same multipliers), over a fixed sample. Held-out
        episodes without a success borrow the training goal states, so the figure still exists."""
        if val.success is None or not val.success.any():
            val = self._with_training_goals(val)
        try:
            held = QrlObjective(self.step, self.batch, val)
        except DatasetError:  # no held-out transition
            return float("nan")
        held.raw_multipliers = self.raw_multipliers
        rng = np.random.default_rng(0)
        return float(np.mean([float(held.lagrangian(model, rng)[0]) for _ in range(4)]))

    def _with_training_goals(self, val: EpisodeStates) -> EpisodeStates:
        """`val` plus one single-state successful episode per training goal state."""
        goals = self.states[self.goals].numpy()
        n = len(goals)
        return EpisodeStates(
            np.concatenate([val.states, goals]),
            np.concatenate([val.starts, len(val.states) + np.arange(n)]).astype(np.int64),
            np.concatenate([val.sizes, np.ones(n, np.int64)]),
            np.concatenate([val.source, np.full(n, -1)]),
            np.concatenate([np.zeros(len(val.sizes), bool) if val.success is None else val.success, np.ones(n, bool)]),
        )

    def multipliers(self) -> dict[str, float]:
        values = F.softplus(self.raw_multipliers).detach().tolist()
        return dict(zip(CONSTRAINTS, values, strict=True))


class QrlEpochs:
    """`QrlObjective` cut into epochs: as many steps as it takes to draw every anchor once."""

    def __init__(self, config: FitConfig, train: EpisodeStates, world: int):
        self.objective = QrlObjective(config.step, config.batch, train, world)

    def set_data(self, train: EpisodeStates) -> None:
        self.objective.set_data(train)

    def parameters(self) -> list[torch.nn.Parameter]:
        return []  # the multipliers have their own (ascent) optimiser

    def epoch(
        self, model: torch.nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        updates = same_length(self.objective.updates_per_epoch())
        for loss in self.objective.losses(model, rng, updates):
            yield loss, 1

    def validation(self, encoder: torch.nn.Module, val: EpisodeStates) -> float:
        return self.objective.validation(encoder, val)


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> QrlEpochs:
    return QrlEpochs(config, train, world)
