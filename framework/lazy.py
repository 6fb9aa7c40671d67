"""Deferred imports of heavy libraries (cv2, scipy, trimesh): the module object now, its code on first use.

``posekit plugins`` and ``validate`` import every plugin module for its ``Params``. Those modules
name OpenCV, SciPy and trimesh at top level, which together cost about a second of start-up, so
the framework binds them with :func:`lazy_module` instead of ``import``. The library runs when an
attribute is first read, i.e. when a stage first does real work. ``import cv2`` elsewhere then
returns the same object.
"""

from __future__ import annotations

import importlib.util
import sys
import threading
from types import ModuleType

_LOCK = threading.Lock()
_DEFERRED: list[str] = []  # names bound by lazy_module, in order


def lazy_module(name: str) -> ModuleType:
    """``name`` as a module whose code runs on first attribute access (``importlib.util.LazyLoader``).

    A dotted name's parent package is imported for real (``scipy`` for ``scipy.ndimage``), so keep
    parents cheap: bind ``scipy.spatial`` and read ``spatial.transform.Rotation``, not the
    submodule. An already imported module is returned as it is.

    Raises:
        ModuleNotFoundError: ``name`` is not installed (raised here, at import time, not on first use).
    """
    with _LOCK:
        if name in sys.modules:
            return sys.modules[name]
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            raise ModuleNotFoundError(f"no module named {name!r}", name=name)
        loader = importlib.util.LazyLoader(spec.loader)
        spec.loader = loader
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        loader.exec_module(module)
        _DEFERRED.append(name)
        parent, _, child = name.rpartition(".")
        if parent:
            setattr(sys.modules[parent], child, module)
        return module


def warm() -> list[str]:
    """Run the code of every module bound by :func:`lazy_module` now; returns their names.

    A worker calls this before its first frame, so that the first frame's time is not the imports'.
    """
    with _LOCK:
        names = list(_DEFERRED)
    for name in names:
        sys.modules[name].__dict__  # noqa: B018  (any attribute read runs a deferred module's code)
    return names
