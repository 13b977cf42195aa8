"""torch.distributed for `fit-encoder` under torchrun: gloo on CPU, episodes split across ranks."""

from __future__ import annotations

import os

import torch.distributed as dist


def launched_by_torchrun() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def init_from_env() -> None:
    """Join the process group torchrun describes in the environment (no-op when alone)."""
    if launched_by_torchrun() and not dist.is_initialized():
        dist.init_process_group(backend="gloo")


def rank_and_world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_main() -> bool:
    return rank_and_world()[0] == 0


def shutdown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
