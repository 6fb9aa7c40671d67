"""Fan-in selector: merge several upstream lists and keep the best-scoring items per object."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from posekit.stages import Models, Selector, StageParams
from posekit.types import Frame

__all__ = ["BestScoreSelector"]


class BestScoreSelector(Selector):
    """Keeps the ``top_k`` highest-scoring items of each ``obj_id`` across all inputs.

    With several estimators or refiners fed by one detector, this picks, per object, the
    hypothesis its producer scored best (ties keep the earlier input).
    """

    class Params(StageParams):
        top_k: int = Field(1, ge=1, le=10_000, description="items kept per obj_id")

    def select(self, *, frame: Frame, inputs: list[list[Any]], models: Models) -> list[Any]:
        items = [item for group in inputs for item in group]
        if not items:
            return []
        obj_ids = np.array([-1 if getattr(i, "obj_id", None) is None else i.obj_id for i in items])
        scores = np.array([float(getattr(i, "score", 0.0)) for i in items])
        order = np.lexsort((np.arange(len(items)), -scores, obj_ids))  # by obj_id, then best score
        sorted_ids = obj_ids[order]
        first = np.searchsorted(sorted_ids, sorted_ids, side="left")
        rank = np.arange(len(order)) - first
        keep = np.sort(order[rank < self.params.top_k])
        return [items[i] for i in keep]
