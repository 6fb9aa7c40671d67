"""The object library: every paper's objects by name, built once per (name, obj_id)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from posekit.datasets.objects.brake import brake_plate
from posekit.datasets.objects.grocery import GROCERY
from posekit.datasets.objects.noodle_cups import _noodle_cup
from posekit.datasets.objects.parts import _bit, _board, _screw, chair_back, chair_leg, chair_seat
from posekit.datasets.objects.tableware import _bowl_profile, _cup_profile, _plate_profile, _tableware
from posekit.datasets.objects.tools import tool_black, tool_green, tool_yellow
from posekit.errors import InputError
from posekit.types import ObjectModel


def _with_id(fn: Callable[[int], ObjectModel]) -> Callable[[], ObjectModel]:
    def build() -> ObjectModel:
        return fn(1)

    build.__doc__ = fn.__doc__
    return build


_BUILDERS: dict[str, Callable[[int], ObjectModel]] = {
    # paper 000
    "cup_noodle": _noodle_cup("cup_noodle"),
    "cup_noodle_curry": _noodle_cup("cup_noodle_curry"),
    "cup_noodle_seafood": _noodle_cup("cup_noodle_seafood"),
    # paper 001
    "tool_yellow": tool_yellow,
    "tool_green": tool_green,
    "tool_black": tool_black,
    # paper 002
    "brake_plate": brake_plate,
    # paper 003: ten tableware items, as in the paper's dataset
    "plate_small": _tableware("plate_small", "plate", _plate_profile(0.080, 0.016), (0.95, 0.95, 0.93)),
    "plate_medium": _tableware("plate_medium", "plate", _plate_profile(0.105, 0.020), (0.92, 0.90, 0.84)),
    "plate_large": _tableware("plate_large", "plate", _plate_profile(0.135, 0.025), (0.72, 0.82, 0.90)),
    "bowl_small": _tableware("bowl_small", "bowl", _bowl_profile(0.055, 0.055, 0.025), (0.62, 0.08, 0.07)),
    "bowl_medium": _tableware("bowl_medium", "bowl", _bowl_profile(0.075, 0.068, 0.032), (0.95, 0.95, 0.93)),
    "bowl_large": _tableware("bowl_large", "bowl", _bowl_profile(0.095, 0.085, 0.040), (0.55, 0.70, 0.55)),
    "cup_mug": _tableware(
        "cup_mug", "cup", _cup_profile(0.041, 0.040, 0.095), (0.95, 0.95, 0.93), handle=(0.041, 0.040, 0.095, 0.022)
    ),
    "cup_tea": _tableware(
        "cup_tea", "cup", _cup_profile(0.045, 0.030, 0.060), (0.90, 0.88, 0.80), handle=(0.045, 0.030, 0.060, 0.016)
    ),
    "cup_espresso": _tableware(
        "cup_espresso",
        "cup",
        _cup_profile(0.031, 0.025, 0.055),
        (0.07, 0.07, 0.08),
        handle=(0.031, 0.025, 0.055, 0.013),
    ),
    "cup_yunomi": _tableware("cup_yunomi", "cup", _cup_profile(0.035, 0.030, 0.085), (0.45, 0.55, 0.62)),
    # paper 004
    "board_long": _board("board_long", (0.600, 0.080, 0.018)),
    "board_wide": _board("board_wide", (0.400, 0.200, 0.012)),
    "chair_leg": chair_leg,
    "chair_seat": chair_seat,
    "chair_back": chair_back,
    "screw_m3x12": _screw("screw_m3x12", 0.003, 0.012),
    "screw_m4x20": _screw("screw_m4x20", 0.004, 0.020),
    "screw_m5x30": _screw("screw_m5x30", 0.005, 0.030),
    "bit_ph2": _bit("bit_ph2", "phillips"),
    "bit_slot6": _bit("bit_slot6", "slot"),
    "bit_hex4": _bit("bit_hex4", "hex"),
    # the cluttered tabletop and the shelf of printed boxes and cans
    **GROCERY,
}

#: name → builder of the object with obj_id 1 (use :func:`get_object` for another id).
LIBRARY: dict[str, Callable[[], ObjectModel]] = {name: _with_id(fn) for name, fn in _BUILDERS.items()}

#: The library names of each paper's objects.
PAPER_OBJECTS: dict[str, tuple[str, ...]] = {
    "000": ("cup_noodle", "cup_noodle_curry", "cup_noodle_seafood"),
    "001": ("tool_yellow", "tool_green", "tool_black"),
    "002": ("brake_plate",),
    "003": ("plate_small", "plate_medium", "plate_large", "bowl_small", "bowl_medium", "bowl_large",
            "cup_mug", "cup_tea", "cup_espresso", "cup_yunomi"),
    "004": ("board_long", "board_wide", "chair_leg", "chair_seat", "chair_back",
            "screw_m3x12", "screw_m4x20", "screw_m5x30", "bit_ph2", "bit_slot6", "bit_hex4"),
}  # fmt: skip

_CACHE: dict[tuple[str, int], ObjectModel] = {}


def object_names() -> list[str]:
    """The library's object names, sorted."""
    return sorted(_BUILDERS)


def get_object(name: str, obj_id: int = 1) -> ObjectModel:
    """The library object ``name`` with id ``obj_id`` (built once per (name, id), then cached).

    Raises:
        InputError: an unknown name (the message lists the known ones) or a bad id.
    """
    if name not in _BUILDERS:
        raise InputError(f"object {name!r} is not in the library; known: {', '.join(object_names())}")
    if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id < 1:
        raise InputError(f"obj_id: expected a positive integer, got {obj_id!r}")
    key = (name, int(obj_id))
    if key not in _CACHE:
        _CACHE[key] = _BUILDERS[name](int(obj_id))
    return _CACHE[key]
