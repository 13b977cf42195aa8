"""Goal centres: k-means (scikit-learn) over encoded goal states, and the distance to them.

`--from final` takes the final states of successful episodes (the task's goal); `--from initial`
takes the initial states of episodes, for skill chaining: the next skill's starting states are
the goal of the skill before it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tdrp_cli.artifacts import FileFields, atomic_torch_save, read_torch_file
from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.io import encoder_fingerprint
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import DatasetError, OptionError

GOALS_FORMAT = "tdrp.goals"
GOALS_VERSION = 1
SOURCES = ("final", "initial")
MODES = ("goal", "chain")  # what a goal set from each source is for: the task's goal, or the next skill


def check_goal_options(source: str, clusters: int) -> None:
    """`--from` and `--clusters`, checked before any file is read."""
    if source not in SOURCES:
        raise OptionError(f"--from {source!r}: expected one of {', '.join(SOURCES)}")
    if clusters < 1:
        raise OptionError(f"--clusters must be >= 1, got {clusters}")


def fit_centres(embeddings: np.ndarray, clusters: int, seed: int = 0) -> np.ndarray:
    """(k, d) k-means centres, k = min(clusters, distinct states): fewer states than clusters
    gives one centre per distinct state."""
    if clusters < 1:
        raise OptionError(f"--clusters must be >= 1, got {clusters}")
    if len(embeddings) == 0:
        raise DatasetError("no goal states to cluster")
    if not np.isfinite(embeddings).all():  # a finite encoder of finite data gives none; say so if it does
        raise DatasetError("the encoder maps some goal states to NaN or inf (values beyond its float range?)")
    # imported here: every command that reads a reward model imports this module, and most never cluster
    from sklearn.cluster import KMeans

    distinct = len(np.unique(embeddings, axis=0))
    k = min(clusters, distinct)
    model = KMeans(n_clusters=k, n_init=10, random_state=seed).fit(embeddings.astype(np.float64))
    return model.cluster_centers_.astype(np.float32)


def goal_distance(embeddings: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """min_k ||z - c_k|| for each row of `embeddings`."""
    diff = embeddings[:, None, :] - centres[None, :, :]
    return np.sqrt(np.min(np.einsum("nkd,nkd->nk", diff, diff), axis=1))


def goal_states(data: Dataset, source: str) -> np.ndarray:
    """The raw states the goal set is made of."""
    if source == "final":
        states = data.final_obs[data.episode_success]
        if len(states) == 0:
            raise DatasetError(f"{data.shards[0]}: no successful episode, so no goal states (--from final)")
        return states
    if source == "initial":  # where the next skill's successful runs began (the paper's 3.2)
        starts = data.episode_starts[data.episode_success]
        if len(starts) == 0:
            raise DatasetError(f"{data.shards[0]}: no successful episode, so no initial states (--from initial)")
        return data.obs[starts]
    raise OptionError(f"--from {source!r}: expected one of {', '.join(SOURCES)}")


@dataclass(frozen=True)
class GoalSet:
    """Centres in an encoder's embedding space, tied to that encoder by its fingerprint."""

    centres: np.ndarray  # (k, d)
    source: str  # final | initial
    encoder_fingerprint: str
    states: int  # goal states clustered
    start_distance: float  # mean distance of the data's initial states to the centres (a scale)
    env_spec: str
    goal_states: np.ndarray | None = None  # the raw states clustered, so online TDRP can re-encode them

    @property
    def mode(self) -> str:
        return MODES[SOURCES.index(self.source)]

    def save(self, path: Path) -> None:
        atomic_torch_save(
            {
                "format": GOALS_FORMAT,
                "version": GOALS_VERSION,
                "centres": torch.from_numpy(self.centres),
                "source": self.source,
                "mode": self.mode,
                "encoder_fingerprint": self.encoder_fingerprint,
                "states": self.states,
                "start_distance": self.start_distance,
                "env_spec": self.env_spec,
                "goal_states": torch.from_numpy(self.goal_states) if self.goal_states is not None else None,
            },
            path,
        )

    @classmethod
    def load(cls, path: Path) -> GoalSet:
        """Every field checked (type, shape, finite): a bad one is one line naming it."""
        fields = FileFields(read_torch_file(path, "tdrp goals", GOALS_FORMAT, GOALS_VERSION), path, "goals file")
        centres = fields.tensor("centres", (None, None))
        source = fields.text("source", SOURCES)
        mode = fields.text("mode", MODES, default=None)
        if mode is not None and mode != MODES[SOURCES.index(source)]:
            raise fields.fail("mode", f"is {mode!r}, but the centres are from the {source} states")
        states = fields.tensor("goal_states", (None, None), optional=True)
        return cls(
            centres.float().numpy(),
            source,
            fields.text("encoder_fingerprint"),
            fields.integer("states", minimum=1),
            fields.number("start_distance", minimum=0),
            fields.text("env_spec"),
            states.float().numpy() if states is not None else None,
        )


def cluster_goals(
    encoder: Encoder,
    states: np.ndarray,
    start_states: np.ndarray,
    source: str = "final",
    clusters: int = 10,
    seed: int = 0,
    env_spec: str = "",
) -> GoalSet:
    """Encode raw goal states and cluster them; `start_states` give the set's distance scale."""
    centres = fit_centres(encoder.encode(states), clusters, seed)
    start = goal_distance(encoder.encode(start_states), centres) if len(start_states) else [0.0]
    return GoalSet(
        centres,
        source,
        encoder_fingerprint(encoder),
        len(states),
        float(np.mean(start)),
        env_spec,
        states.astype(np.float32),
    )


def make_goals(encoder: Encoder, data: Dataset, source: str = "final", clusters: int = 10, seed: int = 0) -> GoalSet:
    """Encode the goal states of `data` and cluster them."""
    if data.obs.shape[1] != encoder.config.obs_dim:
        raise DatasetError(
            f"{data.shards[0]}: {data.obs.shape[1]}-d observations, the encoder takes {encoder.config.obs_dim}"
        )
    states = goal_states(data, source)
    return cluster_goals(encoder, states, data.obs[data.episode_starts], source, clusters, seed, data.meta.env_spec)
