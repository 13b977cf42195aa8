"""Fit phi on logged trajectories, in one process or under torchrun (DDP, episodes split across
ranks), with any objective of the registry in encoder/objectives/ (`--method`).

What is method-specific (the loss, its defaults, whether it runs under torchrun) lives with the
objective; this module is what every method shares: the options, the split into held-out
episodes, the normaliser, the optimiser and the epochs. Every method writes the same encoder file.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.distributed as dist

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder import objectives
from tdrp_cli.encoder.distributed import rank_and_world
from tdrp_cli.encoder.episodes import EpisodeStates  # also imported from here by the callers
from tdrp_cli.encoder.finite import check_finite_epoch
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.encoder.objectives import DEFAULT_METHOD, DEFAULT_STEP, Objective, check_world
from tdrp_cli.errors import DatasetError, OptionError

# fields FitConfig gained after encoders were in use, with the default that is the old behaviour
ADDED_LATER = {"ignore_episode_constants": False, "ignore_columns": ()}


@dataclass(frozen=True)
class FitConfig:
    """Training options of `tdrp fit-encoder`; every field is a command-line option.

    A method that trains nothing (`--method identity`) has epochs and batch 0 whatever was
    asked, so the file records what was done."""

    step: int = DEFAULT_STEP
    dim: int = 32
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "silu"
    epochs: int | None = None  # None: the method's default
    batch: int | None = None  # anchors per gradient step; None: the method's default
    max_updates: int | None = None  # gradient steps at most, whatever the epochs; None: the method's default
    lr: float = 1e-3
    val_frac: float = 0.1
    seed: int = 0
    only_success: bool = False
    method: str = DEFAULT_METHOD
    ignore_episode_constants: bool = False  # phi ignores the columns no training episode changes
    ignore_columns: tuple[str, ...] = ()  # and these, by observation name (a maze's velocities, say)

    def __post_init__(self) -> None:
        method = objectives.method(self.method)
        for name in ("epochs", "batch", "max_updates"):
            if getattr(self, name) is None or not method.trains:
                object.__setattr__(self, name, getattr(method, name))
        trained = method.trains
        checks = [
            (self.step >= 1, "--step must be >= 1"),
            (self.dim >= 1, "--dim must be >= 1"),
            (all(h >= 1 for h in self.hidden), "--hidden sizes must be >= 1"),
            (self.epochs >= 1 or not trained, "--epochs must be >= 1"),
            (self.batch >= 1 or not trained, "--batch must be >= 1"),
            (self.max_updates is None or self.max_updates >= 1, "--max-updates must be >= 1"),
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
        """As recorded in encoder files and cache keys; a field added later is left out at its
        default, so a fit made before it existed is recorded, and keyed, as it was."""
        record = {**asdict(self), "hidden": list(self.hidden)}
        record = {k: v for k, v in record.items() if k not in ADDED_LATER or v != ADDED_LATER[k]}
        return record | ({"ignore_columns": list(self.ignore_columns)} if self.ignore_columns else {})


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
        self,
        config: FitConfig,
        train: EpisodeStates,
        val: EpisodeStates | None,
        encoder: Encoder | None = None,
        named: tuple[int, ...] = (),
    ):
        """`named`: the columns `config.ignore_columns` names (fit_encoder finds them in the data)."""
        self.config = config
        self.method = objectives.method(config.method)
        self.train, self.val = train, val
        self.rank, self.world = rank_and_world()
        check_world(config.method, self.world)
        torch.manual_seed(config.seed)
        if encoder is None:
            kind = "mlp" if self.method.trains else "identity"
            obs_dim = train.states.shape[1]
            constants = self._episode_constants(train) if config.ignore_episode_constants else ()
            ignored = tuple(sorted({*constants, *named}))
            if len(ignored) == train.states.shape[1]:
                raise OptionError("--ignore-columns and --ignore-episode-constants leave phi no column to read")
            encoder = Encoder(EncoderConfig(obs_dim, config.dim, config.hidden, config.activation, kind, ignored))
            encoder.set_normaliser(*self._moments(train.states))
        self.encoder = encoder  # given: keep training it (online TDRP), normaliser unchanged
        self.objective: Objective = self.method.build(config, train, self.encoder, self.world, self._all_max)
        weights = [*self.encoder.parameters(), *self.objective.parameters()]
        if not weights and self.method.trains:
            raise OptionError("the identity encoder has no weights to train")
        self.model: torch.nn.Module = self.encoder
        if self.world > 1 and weights:  # DDP broadcasts rank 0's initial weights and averages gradients
            self.model = torch.nn.parallel.DistributedDataParallel(self.encoder)
        self.optimizer = torch.optim.Adam(weights, lr=config.lr) if weights else None
        self.rng = np.random.default_rng([config.seed, self.rank])
        self.updates = 0  # gradient steps taken (max_updates bounds them)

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

    def _episode_constants(self, train: EpisodeStates) -> tuple[int, ...]:
        """The columns no training episode (on any rank) changes. Pulling states of one episode
        together and pushing apart those far apart in it never sees such a column move, so all
        it can learn from one is which episode a state is from, a shortcut for the push (a maze's
        goal, drawn once per episode, made the landscape swing with each draw: bench/LAYOUTS.md)."""
        varies = torch.from_numpy(train.varying_columns().astype(np.int64))
        if self.world > 1:
            dist.all_reduce(varies, op=dist.ReduceOp.MAX)
        return tuple(int(i) for i in np.flatnonzero(varies.numpy() == 0))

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

    def train_epoch(self, budget: int | None = None) -> float:
        """One pass over the data, or its first `budget` gradient steps (every rank takes as many)."""
        self.model.train()
        total, count, taken = 0.0, 0, 0
        for loss_sum, n in self.objective.epoch(self.model, self.rng, self._same_length):
            assert self.optimizer is not None, "an objective with no weights yielded a loss"
            self.optimizer.zero_grad(set_to_none=True)
            (loss_sum / n).backward()
            self.optimizer.step()
            total, count, taken = total + float(loss_sum.detach()), count + n, taken + 1
            if budget is not None and taken >= budget:
                break
        self.updates += taken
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
        """One report per epoch; none for a method that trains nothing (config.epochs is 0). Stops
        early once `max_updates` gradient steps are taken: a bound on the cost of large data."""
        history, cap = [], self.config.max_updates
        for epoch in range(1, self.config.epochs + 1):
            started = time.perf_counter()
            train_loss = self.train_epoch(None if cap is None else cap - self.updates)
            report = EpochReport(epoch, self.config.epochs, train_loss, self.val_loss(), time.perf_counter() - started)
            check_finite_epoch(report, self.config.method)
            history.append(report)
            if on_epoch is not None:
                on_epoch(report)
            if cap is not None and self.updates >= cap:
                break
        return history


@dataclass
class FitResult:
    encoder: Encoder
    history: list[EpochReport]
    updates: int  # gradient steps taken
    train_episodes: np.ndarray
    val_episodes: np.ndarray


def named_columns(data: Dataset, config: FitConfig) -> tuple[int, ...]:
    """The indices of the observation columns `--ignore-columns` names (`matching_columns`); an
    entry may name the observables of the env that recorded the data (robosuite's), which is built
    only if some entry names no column."""
    names = list(data.meta.obs_names)

    def sources() -> list[str] | None:
        from tdrp_cli.envs import observable_columns  # here: building an env costs seconds, asked once

        found = observable_columns(data.meta.env_spec) or {}
        return [found[n] for n in names] if all(n in found for n in names) else None

    return matching_columns(names, config.ignore_columns, sources)


def _matcher(entry: str) -> Callable[[str], bool]:
    """A column's name, or a pattern in which `*` stands for any characters and `?` for one, all
    else literal (names hold brackets)."""
    if "*" not in entry and "?" not in entry:
        return entry.__eq__
    return re.compile(re.escape(entry).replace(r"\*", ".*").replace(r"\?", ".")).fullmatch


def matching_columns(
    names: list[str], entries: tuple[str, ...], sources: Callable[[], list[str] | None] | None = None
) -> tuple[int, ...]:
    """The indices, in column order, of the columns `entries` name: each a column's name or a
    pattern of names (`_matcher`: `robot0_proprio-state*` is every column of the robot's own
    state), or else, where `sources` gives the observable behind each column, an observable's name
    or a pattern of them (`robot?_joint*`: every joint observable, inside the concatenated robot
    state). An entry that names nothing is an error."""
    chosen: set[int] = set()
    unknown = []
    observables: list[str] | None = None
    asked = sources is None  # sources is asked once at most: it may build an env
    for entry in entries:
        match = _matcher(entry)
        matched = {i for i, name in enumerate(names) if match(name)}
        if not matched and not asked:
            observables, asked = sources(), True
        if not matched and observables:
            matched = {i for i, source in enumerate(observables) if match(source)}
        if not matched:
            unknown.append(entry)
        chosen |= matched
    if unknown:
        valid = ", ".join(names)
        valid += f"; or an observable: {', '.join(dict.fromkeys(observables))}" if observables else ""
        raise OptionError(f"--ignore-columns: {', '.join(unknown)} not among the data's columns ({valid})")
    return tuple(sorted(chosen))


def fit_encoder(data: Dataset, config: FitConfig, on_epoch: Callable[[EpochReport], None] | None = None) -> FitResult:
    """Train phi on `data`. Under torchrun each rank trains on its share of the episodes."""
    train_episodes, val_episodes = split_episodes(data, config)
    rank, world = rank_and_world()
    mine = train_episodes[rank::world]
    if len(mine) == 0:
        raise DatasetError(f"{len(train_episodes)} training episodes cannot be split across {world} ranks")
    val = EpisodeStates.from_dataset(data, val_episodes) if len(val_episodes) else None
    trainer = Trainer(config, EpisodeStates.from_dataset(data, mine), val, named=named_columns(data, config))
    history = trainer.run(on_epoch)
    return FitResult(trainer.encoder, history, trainer.updates, train_episodes, val_episodes)
