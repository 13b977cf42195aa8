"""Where a policy stalls under a reward model: the model's distance along the policy's own episodes,
beside how far those states are from any state of the demos the encoder was fitted on.

A learned distance is only constrained where the data has transitions; off the demos it
extrapolates, and a policy that maximises the shaped reward finds whatever minimum the
extrapolation left there. Two figures say which case a stall is: the distance it stalls at (a
fraction of its start: a false minimum when it is low and no success follows), and its distance to
the nearest demo state, in the encoder's normalised units, against the demos' own (each demo
episode against the others: how far apart states of the same manifold are).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdrp_cli.data.reader import Dataset
from tdrp_cli.reward.interface import failure_ends
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.support import NearestLogged, normaliser

ENDS = ("success", "failure", "time limit")  # a failure: the env ended it without a success


@dataclass(frozen=True)
class TaskProgress:
    """How far a task got, read off its observation where robosuite observes it (Wipe's
    `proportion_wiped`): a figure a failure's learned distance cannot give."""

    column: str  # the observation column (its name in the data)
    what: str  # what the figure is, after the number ("of the markers wiped")


def episode_ends(episodes: Dataset) -> list[str]:
    """How each episode of `episodes` ended, as ENDS names it (a failure as the shaping's
    `failure_ends` tells one)."""
    last = episodes.episode_starts + episodes.episode_lengths - 1
    failed = failure_ends(episodes.terminated[last], episodes.truncated[last], episodes.episode_success)
    succeeded = episodes.episode_success
    return ["success" if s else "failure" if f else "time limit" for s, f in zip(succeeded, failed, strict=True)]


def episode_progress(episodes: Dataset, progress: TaskProgress) -> list[float]:
    """The task's progress in each episode's final state."""
    column = list(episodes.meta.obs_names).index(progress.column)
    return [float(x) for x in episodes.final_obs[:, column]]


@dataclass(frozen=True)
class Stall:
    """A set of episodes under one reward model: per episode, the learned distance and the
    distance to the nearest demo state at every step, and whether it succeeded."""

    label: str
    distance: list[np.ndarray]
    off_demos: list[np.ndarray]
    success: list[bool]
    # the demos' own distance to each other (`demos_stall`'s end_off_demos) under the same model:
    # the figure `off_demos` is judged against, since each encoder normalises its own columns by its
    # own data. None for a record kept before stalls carried it
    demos_off: float | None = None
    # how each episode ended (ENDS): an env that ends episodes at a failure can be gamed by ending
    # them; None for a record kept before stalls carried it
    ends: list[str] | None = None
    # the task's own progress at each episode's end (`TaskProgress`), where the task has one
    progress: list[float] | None = None

    def to_record(self) -> dict:
        """Plain lists (4 decimals: the figure's resolution), for a record committed beside the report."""
        rounded = [[round(float(x), 4) for x in d] for d in self.distance]
        off = [[round(float(x), 4) for x in o] for o in self.off_demos]
        entry = {"label": self.label, "distance": rounded, "off_demos": off, "success": list(self.success)}
        if self.demos_off is not None:
            entry["demos_off"] = round(self.demos_off, 4)
        if self.ends is not None:
            entry["ends"] = list(self.ends)
        if self.progress is not None:
            entry["progress"] = [round(float(x), 4) for x in self.progress]
        return entry

    @classmethod
    def from_record(cls, entry: dict) -> Stall:
        arrays = [[np.asarray(x, dtype=float) for x in entry[k]] for k in ("distance", "off_demos")]
        success = [bool(s) for s in entry["success"]]
        return cls(entry["label"], *arrays, success, entry.get("demos_off"), entry.get("ends"), entry.get("progress"))

    def lengths(self) -> list[int]:
        return [len(d) for d in self.distance]  # the states each step acted in

    def _episodes(self, succeeded: bool | None) -> list[int]:
        return [i for i, s in enumerate(self.success) if succeeded is None or s == succeeded]

    def end_fraction(self, succeeded: bool | None = False) -> float | None:
        """Where the failures stall: the median over them of the last half's median distance, as a
        fraction of the start's (None without one). A success ends its episode within steps of the
        distance falling, so its last half says little: `success_fraction` is its figure."""
        chosen = self._episodes(succeeded)
        if not chosen:
            return None
        d = self.distance
        return float(np.median([np.median(d[i][len(d[i]) // 2 :]) / max(d[i][0], 1e-9) for i in chosen]))

    def success_fraction(self) -> float | None:
        """The median over the successes of the distance at the success, as a fraction of the start's."""
        chosen = self._episodes(True)
        if not chosen:
            return None
        return float(np.median([self.distance[i][-1] / max(self.distance[i][0], 1e-9) for i in chosen]))

    def end_off_demos(self, succeeded: bool | None = None) -> float | None:
        """The median over those episodes (every one by default) of the last half's median distance
        to the nearest demo state."""
        chosen = self._episodes(succeeded)
        if not chosen:
            return None
        return float(np.median([np.median(self.off_demos[i][len(self.off_demos[i]) // 2 :]) for i in chosen]))


def _normalised(model: RewardModel, obs: np.ndarray) -> np.ndarray:
    """The encoder's normalised observations, the columns it reads (as the reward's support sees them)."""
    return normaliser(model.encoder)(obs)


def stall_of(
    label: str, model: RewardModel, demos: Dataset, episodes: Dataset, progress: TaskProgress | None = None
) -> Stall:
    """`episodes` (a policy's) seen by `model` and measured against every state of `demos` (the
    ones its encoder was fitted on), beside the demos' own distance to each other; how each
    episode ended, and the task's progress at its end where `progress` reads one."""
    nearest = NearestLogged(_normalised(model, demos.obs))  # the reward's support guard's search
    distance, off = [], []
    for e in range(episodes.num_episodes):
        obs = episodes.obs[episodes.episode_slice(e)]
        distance.append(model.distance(obs))
        off.append(nearest(_normalised(model, obs))[0])
    own = demos_stall(model, demos).end_off_demos()
    success = [bool(s) for s in episodes.episode_success]
    reached = episode_progress(episodes, progress) if progress else None
    return Stall(label, distance, off, success, own, episode_ends(episodes), reached)


def demos_stall(model: RewardModel, demos: Dataset, count: int = 3) -> Stall:
    """The first `count` successful demo episodes, each measured against the other demos only."""
    chosen = [e for e in range(demos.num_episodes) if demos.episode_success[e]][:count]
    episode_of_step = np.repeat(np.arange(demos.num_episodes), demos.episode_lengths)
    distance, off = [], []
    for e in chosen:
        others = NearestLogged(_normalised(model, demos.obs[episode_of_step != e]))
        obs = demos.obs[demos.episode_slice(e)]
        distance.append(model.distance(obs))
        off.append(others(_normalised(model, obs))[0])
    return Stall("expert demos (each against the others)", distance, off, [True] * len(chosen))


def stall_figure(title: str, stalls: list[Stall], path) -> None:
    """Two panels over env steps: the learned distance, and the distance to the nearest demo state."""
    import matplotlib.pyplot as plt

    legend = 0.16 * len(stalls)  # inches: a line per policy
    fig, axes = plt.subplots(1, 2, figsize=(10, 4 + legend))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, stall in enumerate(stalls):
        colour = "0.5" if k == 0 else colours[(k - 1) % len(colours)]
        for i, (d, o) in enumerate(zip(stall.distance, stall.off_demos, strict=True)):
            label = stall.label if i == 0 else None
            style = "-" if stall.success[i] else "--"
            axes[0].plot(d, style, color=colour, lw=1, label=label)
            axes[1].plot(o, style, color=colour, lw=1, label=label)
    # a perturbed start can lie far from every other demo: its first steps would flatten the rest
    top = max(np.percentile(o, 99) for stall in stalls for o in stall.off_demos)
    axes[1].set_ylim(0, 1.15 * top)
    axes[0].set_ylabel("learned distance to the goal set")
    axes[1].set_ylabel("to the nearest demo state (normalised)")
    for ax in axes:
        ax.set_xlabel("env step")
    fig.suptitle(f"{title}\n(solid: success, dashed: failure)", fontsize=10)
    # below the panels, one line per policy: inside, a long list of labels hides the curves
    fig.legend(*axes[0].get_legend_handles_labels(), fontsize=7, loc="lower center", ncol=1, frameon=False)
    fig.tight_layout(rect=(0, (legend + 0.1) / (4 + legend), 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)
