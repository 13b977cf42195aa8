"""Env spec strings: `family[:name][?key=value&...]`, the one way every command names an env."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from tdrp_cli.errors import EnvSpecError

FAMILIES = ("maze", "robosuite", "gym")
# Bounds no sane run comes near, so that a typo fails at once instead of filling memory or disk.
MAX_DISTRACTORS = 4096  # noise dims appended to each observation (the figures use 16)
MAX_STEPS = 100_000  # an episode's time limit; a rollout holds its episode in memory (defaults: 500 to 1000)
MAX_PROCESSES = 256  # parallel envs, one process each (collect --num-envs, train --num-envs)
SPEC_HELP = (
    "valid specs: maze[:umaze|medium|large|detour|random|<layout.txt>], robosuite:<Task>, gym:<id>; "
    "options follow '?' joined by '&', e.g. maze:medium?start=random&distractors=16"
)


@dataclass(frozen=True)
class EnvSpec:
    """A parsed env spec. `options` keeps the text values; each family types its own."""

    family: str
    name: str
    options: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def __str__(self) -> str:
        text = f"{self.family}:{self.name}" if self.name else self.family
        if self.options:
            text += "?" + "&".join(f"{k}={v}" for k, v in self.options.items())
        return text

    def with_options(self, **updates: str) -> EnvSpec:
        """A copy with some options set (used to pin `max_steps` from the command line)."""
        return EnvSpec(self.family, self.name, {**self.options, **updates})


def parse_env_spec(text: str) -> EnvSpec:
    """Parse `maze:medium?start=random&distractors=16` into an `EnvSpec`."""
    if not text or text != text.strip():
        raise EnvSpecError(f"empty or padded env spec {text!r}; {SPEC_HELP}")
    head, _, query = text.partition("?")
    family, _, name = head.partition(":")
    if family not in FAMILIES:
        raise EnvSpecError(f"unknown env family {family!r} in {text!r}; {SPEC_HELP}")
    if family == "maze" and not name:
        name = "medium"
    if not name:
        raise EnvSpecError(f"{text!r} names no environment; {SPEC_HELP}")
    options: dict[str, str] = {}
    if query:
        for item in query.split("&"):
            key, eq, value = item.partition("=")
            if not key or not eq or not value:
                raise EnvSpecError(f"bad option {item!r} in {text!r}: options are key=value")
            if key in options:
                raise EnvSpecError(f"option {key!r} given twice in {text!r}")
            options[key] = value
    return EnvSpec(family, name, options)


def _check_range(spec: EnvSpec, key: str, value, minimum, maximum) -> None:
    if maximum is not None and not minimum <= value <= maximum:
        raise EnvSpecError(f"option {key}={value} in {spec} must be in {minimum}..{maximum}")
    if value < minimum:
        raise EnvSpecError(f"option {key}={value} in {spec} must be >= {minimum}")


def parse_int(spec: EnvSpec, key: str, default: int, minimum: int = 0, maximum: int | None = None) -> int:
    """An integer option, checked against `minimum` (and `maximum`, if given)."""
    raw = spec.options.get(key)
    if raw is None:
        return default
    try:
        value = int(raw)
    except ValueError:
        raise EnvSpecError(f"option {key}={raw!r} in {spec} is not an integer") from None
    _check_range(spec, key, value, minimum, maximum)
    return value


def parse_float(spec: EnvSpec, key: str, default: float, minimum: float, maximum: float | None = None) -> float:
    """A finite number option, checked against `minimum` (and `maximum`, if given)."""
    raw = spec.options.get(key)
    if raw is None:
        return default
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise EnvSpecError(f"option {key}={raw!r} in {spec} is not a finite number")
    _check_range(spec, key, value, minimum, maximum)
    return value


def parse_choice(spec: EnvSpec, key: str, choices: tuple[str, ...]) -> str:
    """An option restricted to `choices`; the first one is the default."""
    value = spec.options.get(key, choices[0])
    if value not in choices:
        raise EnvSpecError(f"option {key}={value!r} in {spec}: expected one of {', '.join(choices)}")
    return value


def parse_literal(raw: str) -> bool | int | float | str:
    """Type a pass-through option (robosuite, gym kwargs): bool, int, float, else the text."""
    lowered = raw.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(raw)
        except ValueError:
            pass
    return raw
