"""Every count or size in a method's Params has an upper bound, and a tiny frame is an InputError."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.errors import ConfigError, InputError
from posekit.registry import get_registry
from posekit.types import CameraIntrinsics, Frame


def _int_fields_without_upper_bound(cls: type) -> list[str]:
    out = []
    for name, info in cls.Params.model_fields.items():
        text = str(info.annotation)
        if "int" not in text or "float" in text or "dict" in text or "tuple" in text or "list" in text:
            continue
        if not any(hasattr(m, "le") or hasattr(m, "lt") for m in info.metadata):
            out.append(name)
    return out


def test_every_integer_param_has_an_upper_bound() -> None:
    registry = get_registry()
    unbounded = {}
    for name in sorted(registry.methods):
        if registry.get(name).distribution not in (None, "posekit"):
            continue
        missing = _int_fields_without_upper_bound(registry.get(name).load())
        if missing:
            unbounded[name] = missing
    assert unbounded == {}


@pytest.mark.parametrize(
    ("params", "field"), [({"n": 1_000_000_000}, "params.n"), ({"roll_samples": 10**8}, "params.roll_samples")]
)
def test_multistart_icp_refuses_huge_counts(params, field) -> None:
    cls = get_registry().get("refiners.multistart_icp").load()
    with pytest.raises(ConfigError, match=rf"{field}: Input should be less than or equal to"):
        cls(params)


@pytest.mark.parametrize("size", [(1, 1), (3, 3), (1, 64)])
def test_template_match_tiny_frame_is_an_input_error(size) -> None:
    from posekit.testing.scenes import plate_contract_scene

    cls = get_registry().get("detectors.template_match").load()
    h, w = size
    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=w / 2, cy=h / 2, width=w, height=h)
    frame = Frame(rgb=None, depth=np.full((h, w), 0.7, np.float32), intrinsics=intr)
    with pytest.raises(InputError, match=r"TemplateMatchDetector: frame .*: depth: image is .* px; needs at least"):
        cls().detect(frame=frame, models=plate_contract_scene().models)
