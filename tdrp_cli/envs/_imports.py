"""Imports of simulator packages that print notices on stderr, which would break stderr's
contract (progress only). One place to keep them quiet."""

from __future__ import annotations

from types import ModuleType


def gymnasium_robotics() -> ModuleType:
    """Import gymnasium_robotics (registering its envs) without its import-time notice."""
    try:
        import farama_notifications

        farama_notifications.notifications.pop("gymnasium_robotics", None)
    except ImportError:  # pragma: no cover - the notice package is optional upstream
        pass
    import gymnasium
    import gymnasium_robotics as module

    gymnasium.register_envs(module)
    return module
