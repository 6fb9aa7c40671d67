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
from pathlib import Path
from types import ModuleType
from typing import Any

_LOCK = threading.Lock()
_DEFERRED: list[str] = []  # names bound by lazy_module, in order
_WARMED = 0  # how many of them warm() has run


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

    Python 3.11's LazyLoader is not safe when two threads touch a module for the first time
    together, so the runner calls this (under the lock, cheap once done) before each frame, and a
    worker before its first frame, so that the first frame's time is not the imports'.
    """
    global _WARMED
    with _LOCK:
        for name in _DEFERRED[_WARMED:]:
            sys.modules[name].__dict__  # noqa: B018  (any attribute read runs a deferred module's code)
        _WARMED = len(_DEFERRED)
        return list(_DEFERRED)


_PLOTLY_DRAWING = "open3d.visualization.draw_plotly"
_PLOTLY_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def open3d() -> ModuleType:
    """``open3d``, imported without loading dash and plotly (a third of its import time).

    ``import open3d`` imports ``open3d.visualization``, which imports its Plotly drawing helpers and
    with them dash and plotly; posekit draws nothing with them. A stand-in for that one submodule
    is registered first: its three functions (and any other attribute) load the real module on
    first use, so ``open3d.visualization.draw_plotly(...)`` still works.
    """
    if "open3d" not in sys.modules:
        with _LOCK:
            _defer_plotly_drawing()
    import open3d as o3d

    return o3d


def _defer_plotly_drawing() -> None:
    if _PLOTLY_DRAWING in sys.modules:
        return
    spec = importlib.util.find_spec("open3d")  # a top-level name: finding it imports nothing
    if spec is None or not spec.submodule_search_locations:
        return
    path = Path(next(iter(spec.submodule_search_locations))) / "visualization" / "draw_plotly.py"
    if not path.is_file():
        return  # another open3d layout: import it as it is
    stand_in = ModuleType(_PLOTLY_DRAWING, "Stand-in of open3d's Plotly helpers; loads them on first use.")
    loaded: list[ModuleType] = []

    def real() -> ModuleType:
        if not loaded:
            real_spec = importlib.util.spec_from_file_location(_PLOTLY_DRAWING, path)
            assert real_spec is not None and real_spec.loader is not None
            module = importlib.util.module_from_spec(real_spec)
            real_spec.loader.exec_module(module)
            loaded.append(module)
        return loaded[0]

    def forward(name: str) -> Any:
        def call(*args: Any, **kwargs: Any) -> Any:
            return getattr(real(), name)(*args, **kwargs)

        call.__name__ = name
        return call

    for name in _PLOTLY_FUNCTIONS:
        setattr(stand_in, name, forward(name))

    def attribute(name: str) -> Any:  # PEP 562; the import system's probes (__path__, ...) load nothing
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(real(), name)

    stand_in.__getattr__ = attribute  # type: ignore[attr-defined]
    sys.modules[_PLOTLY_DRAWING] = stand_in
