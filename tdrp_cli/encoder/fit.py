"""Fit phi on logged trajectories (single process, or DDP under torchrun), with the paper's loss
(`--method tdrp`), the stitched shortest-path objective (`--method qrl`, encoder/qrl.py), or one
of the paper's baselines: a VAE (encoder/vae.py), CURL-style InfoNCE (encoder/contrastive.py) or
the normalised observations themselves (`--method identity`, nothing trained).

Every method writes the same encoder file. Under torchrun each rank trains on its share of the
episodes; vae and contrastive train in one process only, since their extra weights (decoder,
bilinear W) sit outside the DDP-wrapped encoder and the VAE reads phi's hidden layer directly.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np
import torch
import torch.distributed as dist

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.contrastive import ContrastiveObjective
from tdrp_cli.encoder.distributed import rank_and_world
from tdrp_cli.encoder.episodes import EpisodeStates
from tdrp_cli.encoder.loss import WindowPlan, banded_loss, plan_windows
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.encoder.qrl import QrlObjective
from tdrp_cli.encoder.vae import VaeObjective
from tdrp_cli.errors import DatasetError, OptionError

# The sampled objectives need many more, smaller steps than the paper's windowed loss. The
# baselines' defaults fit maze:medium's 27k states in about a minute on one thread.
METHOD_DEFAULTS = {
    "tdrp": {"epochs": 20, "batch": 4096},
    "qrl": {"epochs": 200, "batch": 1024},
    "vae": {"epochs": 100, "batch": 256},
    "contrastive": {"epochs": 120, "batch": 512},
    "identity": {"epochs": 0, "batch": 0},  # nothing is trained
}
SINGLE_PROCESS = ("vae", "contrastive")


def check_world(method: str, world: int) -> None:
    """Refuse torchrun for the methods that train in one process (see the module docstring)."""
    if world > 1 and method in SINGLE_PROCESS:
        raise OptionError(f"--method {method} trains in one process; torchrun runs tdrp, qrl and identity")


@dataclass(frozen=True)
class FitConfig:
    """Training options of `tdrp fit-encoder`; every field is a command-line option.

    `--method identity` trains nothing: its epochs and batch are 0 whatever was asked, so the
    file records what was done."""

    step: int = 50
    dim: int = 32
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "silu"
    epochs: int | None = None  # None: the method's default
    batch: int | None = None  # anchors per gradient step; None: the method's default
    lr: float = 1e-3
    val_frac: float = 0.1
    seed: int = 0
    only_success: bool = False
    method: str = "qrl"  # measured default: see the README, "The encoder"

    def __post_init__(self) -> None:
        if self.method not in METHOD_DEFAULTS:
            raise OptionError(f"--method must be one of {', '.join(METHOD_DEFAULTS)}, not {self.method!r}")
        for name in ("epochs", "batch"):
            if getattr(self, name) is None or self.method == "identity":
                object.__setattr__(self, name, METHOD_DEFAULTS[self.method][name])
        trained = self.method != "identity"
        checks = [
            (self.step >= 1, "--step must be >= 1"),
            (self.dim >= 1, "--dim must be >= 1"),
            (all(h >= 1 for h in self.hidden), "--hidden sizes must be >= 1"),
            (self.epochs >= 1 or not trained, "--epochs must be >= 1"),
            (self.batch >= 1 or not trained, "--batch must be >= 1"),
            (self.lr > 0, "--lr must be > 0"),
            (0 <= self.val_frac < 1, "--val-frac must be in [0, 1)"),
        ]
        for ok, message in checks:
            if not ok:
                raise OptionError(message)

    def anchors_per_window(self, max_states: int) -> int:
        """Anchors per window: the window encodes anchors + 2*step states once, so more anchors
        per window waste fewer encodings, but no more than the longest episode can use."""
        return int(max(1, min(4 * self.step, 512, max_states - 1, self.batch)))

    def to_dict(self) -> dict:
        return {**asdict(self), "hidden": list(self.hidden)}


def split_episodes(data: Dataset, config: FitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Training and held-out episode indices (whole episodes are held out, never single steps)."""
    episodes = np.flatnonzero(data.episode_success) if config.only_success else np.arange(data.num_episodes)
    if config.only_success and len(episodes) == 0:
        raise DatasetError("--only-success: the dataset holds no successful episode")
    episodes = episodes[data.episode_lengths[episodes] >= 1]
    rng = np.random.default_rng(config.seed)
    order = rng.permutation(episodes)
    held = int(round(config.val_frac * len(order)))
    if held >= len(order):
        held = len(order) - 1
    if len(order) - held < 1:
        raise DatasetError("no episode left to train on")
    return np.sort(order[held:]), np.sort(order[:held])


def window_loss(
    encoder: torch.nn.Module, states: torch.Tensor, plan: WindowPlan, anchors: int, step: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Encode each window of `plan` once and return (sum of Eq. 2 over its anchors, anchors)."""
    width = anchors + 2 * step
    index, valid = plan.index(width)
    z = encoder(states[torch.from_numpy(index)].reshape(-1, states.shape[1])).reshape(len(plan), width, -1)
    return banded_loss(z, torch.from_numpy(valid), anchors, step)


def mean_loss(
    encoder: torch.nn.Module, episodes: EpisodeStates, step: int, anchors: int, windows_per_batch: int = 16
) -> torch.Tensor:
    """Eq. 2 averaged over every anchor of `episodes`, in the banded form (differentiable)."""
    plan = plan_windows(episodes.starts, episodes.sizes, anchors)
    states = torch.from_numpy(episodes.states)
    total, count = torch.zeros(()), torch.zeros((), dtype=torch.long)
    for first in range(0, len(plan), windows_per_batch):
        batch = plan.take(np.arange(first, min(first + windows_per_batch, len(plan))))
        loss_sum, counted = window_loss(encoder, states, batch, anchors, step)
        total, count = total + loss_sum, count + counted
    return total / count.clamp(min=1)


class Objective(Protocol):
    """What `Trainer` drives: an epoch of (loss summed over n items, n) per gradient step."""

    def set_data(self, train: EpisodeStates) -> None: ...

    def parameters(self) -> list[torch.nn.Parameter]:
        """Weights of the objective itself (heads, decoder), trained by the encoder's Adam."""
        ...

    def epoch(
        self, model: torch.nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]: ...

    def validation(self, encoder: torch.nn.Module, val: EpisodeStates) -> float: ...


class TdrpObjective:
    """The paper's Eq. 2: an epoch makes every state an anchor once, in windows of its episode."""

    def __init__(self, config: FitConfig, train: EpisodeStates, all_max: Callable[[int], int]):
        self.config, self.all_max = config, all_max
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        self.train = train
        self.anchors = self.config.anchors_per_window(self.all_max(int(train.sizes.max())))
        self.windows_per_batch = max(1, self.config.batch // self.anchors)
        self.states = torch.from_numpy(train.states)

    def parameters(self) -> list[torch.nn.Parameter]:
        return []

    def epoch(
        self, model: torch.nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        plan = plan_windows(self.train.starts, self.train.sizes, self.anchors, rng)
        plan = plan.take(rng.permutation(len(plan))[: same_length(len(plan))])
        for first in range(0, len(plan), self.windows_per_batch):
            batch = plan.take(np.arange(first, min(first + self.windows_per_batch, len(plan))))
            loss_sum, anchors = window_loss(model, self.states, batch, self.anchors, self.config.step)
            if int(anchors):
                yield loss_sum, int(anchors)

    @torch.no_grad()
    def validation(self, encoder: torch.nn.Module, val: EpisodeStates) -> float:
        return float(mean_loss(encoder, val, self.config.step, self.anchors, self.windows_per_batch))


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


class Untrained:
    """`--method identity`: no loss, no steps; only the normaliser comes from the data."""

    def set_data(self, train: EpisodeStates) -> None:
        pass

    def parameters(self) -> list[torch.nn.Parameter]:
        return []

    def epoch(
        self, model: torch.nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        return iter(())

    def validation(self, encoder: torch.nn.Module, val: EpisodeStates) -> float:
        return float("nan")


@dataclass
class EpochReport:
    epoch: int
    epochs: int
    train_loss: float
    val_loss: float | None
    seconds: float


class Trainer:
    """One encoder, its optimiser and its data; `run` does the epochs."""

    def __init__(
        self, config: FitConfig, train: EpisodeStates, val: EpisodeStates | None, encoder: Encoder | None = None
    ):
        self.config = config
        self.train, self.val = train, val
        self.rank, self.world = rank_and_world()
        check_world(config.method, self.world)
        torch.manual_seed(config.seed)
        if encoder is None:
            kind = "identity" if config.method == "identity" else "mlp"
            obs_dim = train.states.shape[1]
            encoder = Encoder(EncoderConfig(obs_dim, config.dim, config.hidden, config.activation, kind))
            encoder.set_normaliser(*self._moments(train.states))
        self.encoder = encoder  # given: keep training it (online TDRP), normaliser unchanged
        self.objective = self._objective(train)
        weights = [*self.encoder.parameters(), *self.objective.parameters()]
        if not weights and config.method != "identity":
            raise OptionError("the identity encoder has no weights to train")
        self.model: torch.nn.Module = self.encoder
        if self.world > 1 and weights:  # DDP broadcasts rank 0's initial weights and averages gradients
            self.model = torch.nn.parallel.DistributedDataParallel(self.encoder)
        self.optimizer = torch.optim.Adam(weights, lr=config.lr) if weights else None
        self.rng = np.random.default_rng([config.seed, self.rank])

    def _objective(self, train: EpisodeStates) -> Objective:
        method, config = self.config.method, self.config
        if method == "qrl":
            return QrlEpochs(config, train, self.world)
        if method == "vae":
            return VaeObjective(self.encoder, config.batch, train)
        if method == "contrastive":
            return ContrastiveObjective(self.encoder.config.out_dim, config.batch, train)
        if method == "identity":
            return Untrained()
        return TdrpObjective(config, train, self._all_max)

    def set_data(self, train: EpisodeStates) -> None:
        """Train on other episodes from now on (online TDRP feeds the policy's recent ones)."""
        self.train = train
        self.objective.set_data(train)

    def _moments(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std of the training states over every rank's episodes."""
        sums = np.zeros((2, states.shape[1]))
        for first in range(0, len(states), 65536):  # in pieces: no float64 copy of all the data
            piece = states[first : first + 65536].astype(np.float64)
            sums += (piece.sum(0), np.square(piece).sum(0))
        total = torch.from_numpy(sums)
        count = torch.tensor([float(len(states))], dtype=torch.float64)
        if self.world > 1:
            dist.all_reduce(total)
            dist.all_reduce(count)
        mean = (total[0] / count).numpy()
        var = np.maximum((total[1] / count).numpy() - mean**2, 0.0)
        return mean, np.sqrt(var)

    def _all_max(self, value: int) -> int:
        if self.world == 1:
            return value
        tensor = torch.tensor([value])
        dist.all_reduce(tensor, op=dist.ReduceOp.MAX)
        return int(tensor)

    def _same_length(self, count: int) -> int:
        """Every rank must take the same number of gradient steps: the fewest any rank has."""
        if self.world == 1:
            return count
        tensor = torch.tensor([count])
        dist.all_reduce(tensor, op=dist.ReduceOp.MIN)
        return int(tensor)

    def train_epoch(self) -> float:
        self.model.train()
        total, count = 0.0, 0
        for loss_sum, n in self.objective.epoch(self.model, self.rng, self._same_length):
            assert self.optimizer is not None, "an objective with no weights yielded a loss"
            self.optimizer.zero_grad(set_to_none=True)
            (loss_sum / n).backward()
            self.optimizer.step()
            total, count = total + float(loss_sum.detach()), count + n
        if self.world > 1:  # report the loss over every rank's anchors
            both = torch.tensor([total, float(count)], dtype=torch.float64)
            dist.all_reduce(both)
            total, count = float(both[0]), int(both[1])
        return total / max(count, 1)

    @torch.no_grad()
    def val_loss(self) -> float | None:
        if self.val is None or len(self.val) == 0:
            return None
        self.encoder.eval()
        return self.objective.validation(self.encoder, self.val)

    def run(self, on_epoch: Callable[[EpochReport], None] | None = None) -> list[EpochReport]:
        """One report per epoch; none for `--method identity` (config.epochs is 0)."""
        history = []
        for epoch in range(1, self.config.epochs + 1):
            started = time.perf_counter()
            train_loss = self.train_epoch()
            report = EpochReport(epoch, self.config.epochs, train_loss, self.val_loss(), time.perf_counter() - started)
            history.append(report)
            if on_epoch is not None:
                on_epoch(report)
        return history


@dataclass
class FitResult:
    encoder: Encoder
    history: list[EpochReport]
    train_episodes: np.ndarray
    val_episodes: np.ndarray


def fit_encoder(data: Dataset, config: FitConfig, on_epoch: Callable[[EpochReport], None] | None = None) -> FitResult:
    """Train phi on `data`. Under torchrun each rank trains on its share of the episodes."""
    train_episodes, val_episodes = split_episodes(data, config)
    rank, world = rank_and_world()
    mine = train_episodes[rank::world]
    if len(mine) == 0:
        raise DatasetError(f"{len(train_episodes)} training episodes cannot be split across {world} ranks")
    val = EpisodeStates.from_dataset(data, val_episodes) if len(val_episodes) else None
    trainer = Trainer(config, EpisodeStates.from_dataset(data, mine), val)
    history = trainer.run(on_epoch)
    return FitResult(trainer.encoder, history, train_episodes, val_episodes)
