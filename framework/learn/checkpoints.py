"""Training checkpoints of posekit's own runs: written atomically, refused when another run's settings wrote them."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

from posekit.errors import ConfigError
from posekit.learn.train import _difference

__all__ = ["load_checkpoint", "save_checkpoint"]


def save_checkpoint(path: Path, state: Mapping[str, Any]) -> None:
    """``torch.save(state)`` to a temporary file, then renamed over ``path`` (a crash leaves the old one)."""
    tmp = path.with_suffix(".tmp")
    torch.save(dict(state), tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, config: Mapping[str, Any], ignore: Iterable[str] = ("workers", "threads")) -> dict:
    """The state in ``path``, whose ``config`` must equal ``config`` apart from the ``ignore`` keys.

    Raises:
        ConfigError: no checkpoint, or one of a run with other settings (each differing field named).
    """
    if not path.is_file():
        raise ConfigError(f"{path}: no checkpoint to resume from", field="resume")
    state = torch.load(path, map_location="cpu", weights_only=False)
    theirs = state["config"]
    skip = set(ignore)
    diff = [_difference(k, theirs.get(k), v) for k, v in config.items() if k not in skip and theirs.get(k) != v]
    if diff:
        raise ConfigError(f"{path}: {'; '.join(diff)}", field="resume")
    return state
