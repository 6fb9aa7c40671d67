"""Per-mesh caches of trained method models, keyed by the mesh's content, not its identity.

A method that trains something per object (PPF hash tables, LINEMOD templates, PAPE view sets)
builds it once per distinct mesh: :func:`model_content_hash` digests the vertices, faces,
colours, texture and the annotations a method may read, so two loads of one mesh share an entry and an
edited mesh never reuses a stale one. :class:`TrainedModelCache` keeps the entries in memory and,
when given a directory, on disk as ``.npz`` files that any later process reuses.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from posekit.types import ObjectModel

__all__ = ["TrainedModelCache", "default_cache_dir", "model_content_hash", "model_key", "persistent_cache"]

T = TypeVar("T")


def model_content_hash(model: ObjectModel) -> str:
    """A 16-hex-digit digest of the model's geometry, colours, texture, symmetries and annotations."""
    h = hashlib.sha1()
    arrays = [model.vertices, model.faces, model.vertex_colors, model.vertex_normals]
    if model.texture is not None:  # appended only when present: untextured models keep their keys
        arrays += [model.uv, model.texture]
    for arr in arrays:
        if arr is None:
            h.update(b"-")
            continue
        a = np.ascontiguousarray(arr)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    for sym in model.symmetries_discrete:
        h.update(np.ascontiguousarray(sym, dtype=np.float64).tobytes())
    h.update(json.dumps(model.annotations, sort_keys=True, default=_jsonable).encode())
    return h.hexdigest()[:16]


_KEYS: weakref.WeakKeyDictionary[ObjectModel, str] = weakref.WeakKeyDictionary()


def model_key(model: ObjectModel) -> str:
    """:func:`model_content_hash`, computed once per model object: a cache key that, unlike
    ``id(model)``, two models with the same content share and a new model never inherits from a
    collected one (models are not changed in place)."""
    key = _KEYS.get(model)
    if key is None:
        key = _KEYS[model] = model_content_hash(model)
    return key


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def default_cache_dir() -> Path:
    """``$POSEKIT_CACHE``, else ``$XDG_CACHE_HOME/posekit``, else ``~/.cache/posekit``."""
    if os.environ.get("POSEKIT_CACHE"):
        return Path(os.environ["POSEKIT_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "posekit"


class TrainedModelCache:
    """What a method trained per mesh, keyed by (content hash, the training params' key).

    Args:
        method: a short name for the method (the on-disk subdirectory).
        max_items: entries kept in memory (least recently used dropped first).
        directory: where ``.npz`` entries persist (None: memory only).
    """

    def __init__(self, method: str, *, max_items: int = 32, directory: Path | None = None) -> None:
        self.method = method
        self.max_items = int(max_items)
        self.directory = None if directory is None else Path(directory) / method
        self._items: OrderedDict[str, Any] = OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def key(model: ObjectModel, params: Mapping[str, Any] | None = None) -> str:
        """The entry's key: the mesh's content hash and a digest of the training params."""
        blob = json.dumps(dict(params or {}), sort_keys=True, default=_jsonable).encode()
        return f"{model_content_hash(model)}-{hashlib.sha1(blob).hexdigest()[:8]}"

    def get(
        self,
        model: ObjectModel,
        params: Mapping[str, Any] | None,
        build: Callable[[], T],
        *,
        to_arrays: Callable[[T], dict[str, np.ndarray]] | None = None,
        from_arrays: Callable[[dict[str, np.ndarray]], T] | None = None,
    ) -> T:
        """The cached entry for ``model`` and ``params``, built by ``build()`` on a miss.

        With a directory and both converters, a miss first looks for the ``.npz`` file and a
        build is written there (atomically, so a crashed run never leaves a half file).
        """
        key = self.key(model, params)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = self._load(key, from_arrays)
        if value is None:
            value = build()
            self._store(key, value, to_arrays)
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)
        return value

    def _path(self, key: str) -> Path | None:
        return None if self.directory is None else self.directory / f"{key}.npz"

    def _load(self, key: str, from_arrays: Callable[[dict[str, np.ndarray]], T] | None) -> T | None:
        path = self._path(key)
        if path is None or from_arrays is None or not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return from_arrays({k: data[k] for k in data.files})
        except (OSError, ValueError, KeyError):
            return None  # a damaged entry is rebuilt (and overwritten)

    def _store(self, key: str, value: T, to_arrays: Callable[[T], dict[str, np.ndarray]] | None) -> None:
        path = self._path(key)
        if path is None or to_arrays is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, **to_arrays(value))
        os.replace(tmp, path)


_PERSISTENT: dict[tuple[str, str], TrainedModelCache] = {}
_PERSISTENT_LOCK = threading.Lock()


def persistent_cache(method: str, *, max_items: int = 32) -> TrainedModelCache:
    """The process's shared cache of ``method`` kept on disk under :func:`default_cache_dir` (read
    when first asked, so that a test or a user setting ``$POSEKIT_CACHE`` gets its own folder)."""
    directory = default_cache_dir()
    with _PERSISTENT_LOCK:
        cache = _PERSISTENT.get((method, str(directory)))
        if cache is None:
            cache = _PERSISTENT[(method, str(directory))] = TrainedModelCache(
                method, max_items=max_items, directory=directory
            )
        return cache
