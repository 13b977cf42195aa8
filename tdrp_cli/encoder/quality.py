"""How well a distance counts transitions inside logged episodes (the paper's Table 1, as numbers),
the figures `fit-encoder` reports on its held-out episodes:

- pairs: Spearman of ||phi(s_i) - phi(s_j)|| against |i - j|, pairs sampled within episodes;
- to-final: Spearman of ||phi(s_t) - phi(s_T)|| against T - t.

Ground truth against a maze lives in `tdrp_cli.eval.metrics`, which builds on these.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.stats import spearmanr

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder, EncoderConfig


def raw_view(encoder: Encoder) -> Encoder:
    """The identity encoder with `encoder`'s normaliser: raw observations, same scaling, the same
    columns ignored."""
    raw = Encoder(EncoderConfig(encoder.config.obs_dim, kind="identity", ignored=encoder.config.ignored))
    with torch.no_grad():
        raw.obs_mean.copy_(encoder.obs_mean)
        raw.obs_std.copy_(encoder.obs_std)
    return raw


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def episode_embeddings(encoder: Encoder, data: Dataset) -> list[np.ndarray]:
    """phi(s_0..s_T) of every episode."""
    states = [data.episode_states(e) for e in range(data.num_episodes)]
    flat = encoder.encode(np.concatenate(states))
    bounds = np.cumsum([0] + [len(s) for s in states])
    return [flat[bounds[i] : bounds[i + 1]] for i in range(len(states))]


def pair_spearman(episodes: list[np.ndarray], rng: np.random.Generator, pairs: int = 256) -> float:
    dists, gaps = [], []
    for z in episodes:
        if len(z) < 2:
            continue
        i, j = rng.integers(len(z), size=(2, pairs))
        keep = i != j
        dists.append(np.linalg.norm(z[i[keep]] - z[j[keep]], axis=1))
        gaps.append(np.abs(i[keep] - j[keep]))
    return spearman(np.concatenate(dists), np.concatenate(gaps)) if dists else float("nan")


def final_spearman(episodes: list[np.ndarray]) -> float:
    dists = [np.linalg.norm(z[:-1] - z[-1], axis=1) for z in episodes if len(z) > 1]
    togo = [np.arange(len(z) - 1, 0, -1) for z in episodes if len(z) > 1]
    return spearman(np.concatenate(dists), np.concatenate(togo)) if dists else float("nan")


def within_episode_figures(encoder: Encoder, data: Dataset, rng: np.random.Generator) -> dict[str, float]:
    """`pairs_spearman` and `final_spearman` of one encoder over `data` (consumes `rng`)."""
    episodes = episode_embeddings(encoder, data)
    return {"pairs_spearman": pair_spearman(episodes, rng), "final_spearman": final_spearman(episodes)}


def held_out_figures(encoder: Encoder, data: Dataset, seed: int = 0) -> dict[str, float]:
    """The within-episode figures of `encoder` and of raw observations, as report keys."""
    report = {}
    for name, model in ((ENCODER_KEY, encoder), (RAW_KEY, raw_view(encoder))):
        figures = within_episode_figures(model, data, np.random.default_rng(seed))
        report.update({f"{name}_{key}": value for key, value in figures.items()})
    return report


# Report keys name what is measured: `encoder_*` for the encoder given, `raw_*` for raw observations.
# Until 0.2 the encoder's keys were `tdrp_*` whatever its method; they stay readable for one release.
ENCODER_KEY, RAW_KEY, LEGACY_KEY = "encoder", "raw", "tdrp"


def with_legacy_keys(report: dict) -> dict:
    """`report` plus a deprecated `tdrp_*` copy of every `encoder_*` key (removed in 0.3)."""
    legacy = {}
    for key, value in report.items():
        for prefix in ("", "val_"):
            if key.startswith(f"{prefix}{ENCODER_KEY}_"):
                legacy[f"{prefix}{LEGACY_KEY}_{key[len(prefix) + len(ENCODER_KEY) + 1 :]}"] = value
    return {**report, **legacy}
