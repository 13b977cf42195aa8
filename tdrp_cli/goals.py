"""Goal centres: k-means (scikit-learn) over encoded goal states, and the distance to them."""

from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans

from tdrp_cli.errors import DatasetError, OptionError


def fit_centres(embeddings: np.ndarray, clusters: int, seed: int = 0) -> np.ndarray:
    """(k, d) k-means centres, k = min(clusters, distinct states): fewer states than clusters
    gives one centre per distinct state."""
    if clusters < 1:
        raise OptionError(f"--clusters must be >= 1, got {clusters}")
    if len(embeddings) == 0:
        raise DatasetError("no goal states to cluster")
    distinct = len(np.unique(embeddings, axis=0))
    k = min(clusters, distinct)
    model = KMeans(n_clusters=k, n_init=10, random_state=seed).fit(embeddings.astype(np.float64))
    return model.cluster_centers_.astype(np.float32)


def goal_distance(embeddings: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """min_k ||z - c_k|| for each row of `embeddings`."""
    diff = embeddings[:, None, :] - centres[None, :, :]
    return np.sqrt(np.min(np.einsum("nkd,nkd->nk", diff, diff), axis=1))
