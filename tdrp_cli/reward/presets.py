"""How large lambda is: the one place its rule lives.

The paper's Table 2 gives lambda per robosuite task. For the maze, lambda is set relative to the
distance's own scale, so that the shaping of a start state is lambda * d(s_0) = START_SHAPING
whatever encoder made the distance (a learned distance's units are arbitrary). Online updates
keep lambda * d(s_0) at its initial value as the distance drifts, by the same rule.
"""

from __future__ import annotations

from tdrp_cli.envs.spec import parse_env_spec
from tdrp_cli.errors import OptionError

TABLE_2 = {"Door": 0.05, "Wipe": 0.01, "NutAssemblySquare": 0.005, "TwoArmPegInHole": 0.0002}
START_SHAPING = 0.5  # maze preset: lambda * (mean distance of the start states) = 0.5
PRESET_NAMES = ("maze", *TABLE_2)


def start_scaled_lambda(start_distance: float, target: float = START_SHAPING) -> float:
    """The lambda that makes lambda * d(s_0) = `target`."""
    return target / max(start_distance, 1e-6)


def preset_lambda(preset: str, start_distance: float) -> float:
    """lambda of a preset: Table 2 for robosuite tasks; `maze`: lambda * d(s_0) = START_SHAPING."""
    if preset in TABLE_2:
        return TABLE_2[preset]
    if preset == "maze":
        return start_scaled_lambda(start_distance)
    raise OptionError(f"unknown preset {preset!r}: expected {', '.join(PRESET_NAMES)}")


def default_preset(env_spec: str) -> str | None:
    """The preset an env spec implies: its robosuite task's Table 2 entry, or `maze`."""
    spec = parse_env_spec(env_spec)
    if spec.family == "maze":
        return "maze"
    if spec.family == "robosuite" and spec.name in TABLE_2:
        return spec.name
    return None
