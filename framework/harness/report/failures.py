"""The grasp and placement failure list: the per-instance outcomes of the evaluation as a table.

The outcomes come from :func:`posekit.harness.evaluate.grasp_outcomes`, the same checks that give
the rates in metrics.json.
"""

from __future__ import annotations

import html
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from posekit.harness.evaluate import InstanceOutcome, grasp_outcomes
from posekit.harness.report.common import _MAX_ERRORS_LISTED, object_label
from posekit.types import FrameId, ObjectModel

#: Columns of the failure table.
FAILURE_HEADERS = ["Pipeline", "Frame", "Object", "Grasp", "Placement"]

_FAILURES_INTRO = (
    "Each valid ground-truth instance (at least 10 % visible) is checked with the pipeline's best-scoring "
    "grasp of that object nearest the instance, on the true pose and mesh (contact, closing width, approach "
    "and support collisions), and with its nearest estimated pose in the 2 mm slot. A missing pose or grasp "
    "counts as a failure. Listed: the instances where either failed, with the reason (the first "
    f"{_MAX_ERRORS_LISTED} of each pipeline)."
)


def instance_outcomes(
    pipeline: str,
    records: Sequence[Mapping[str, Any]],
    frame: Callable[[tuple[int, int]], Any],
    models: Mapping[int, ObjectModel],
    *,
    gripper: Any = None,
) -> list[InstanceOutcome]:
    """Each valid GT instance's outcome, by :func:`~posekit.harness.evaluate.grasp_outcomes`.

    ``frame`` maps (scene_id, im_id) to a :class:`~posekit.types.Frame` with ``gt``, or to a str
    when it cannot be read (skipped). ``pipeline`` is not used.
    """
    del pipeline
    images = {}
    for rec in records:
        key = (rec["scene_id"], rec["im_id"])
        fr = frame((int(key[0]), int(key[1])))
        if not isinstance(fr, str) and fr.gt is not None:
            images[key] = (None, fr.gt, fr.base_from_cam)
    return grasp_outcomes(records, images, models, gripper=gripper).instances


def _outcome_text(ok: bool | None, reason: str) -> str:
    if ok is None:
        return f"n/a ({reason})" if reason else "n/a"
    return "✓ ok" if ok else f"✗ {reason}"


def failure_rows(
    outcomes: Mapping[str, Sequence[InstanceOutcome]], names: Mapping[int, str]
) -> tuple[list[list[str]], dict[str, str]]:
    """The failure table (the first :data:`_MAX_ERRORS_LISTED` failed instances of each pipeline)
    and each pipeline's one-line tally."""
    rows: list[list[str]] = []
    tally: dict[str, str] = {}
    for name, outs in outcomes.items():
        if not outs:
            continue
        n = len(outs)
        g_fail = sum(o.grasp_ok is False for o in outs)
        p_fail = sum(not o.placement_ok for o in outs)
        grasp_part = f"grasp failed on {g_fail} of {n}" if any(o.grasp_ok is not None for o in outs) else "no grasps"
        tally[name] = f"{grasp_part}, placement failed on {p_fail} of {n} instance(s)"
        for o in [o for o in outs if o.failed][:_MAX_ERRORS_LISTED]:
            rows.append(
                [
                    name,
                    str(FrameId(*o.key)),
                    object_label(o.obj_id, names),
                    _outcome_text(o.grasp_ok, o.grasp_reason),
                    _outcome_text(o.placement_ok, o.placement_reason),
                ]
            )
    return rows, tally


def failures_markdown(outcomes: Mapping[str, Sequence[InstanceOutcome]], names: Mapping[int, str]) -> list[str]:
    """The lines of the Markdown failure section (none when no pipeline has outcomes)."""
    rows, tally = failure_rows(outcomes, names)
    if not tally:
        return []
    out = ["## Grasp and placement failures", "", _FAILURES_INTRO, ""]
    out += [f"- {name}: {text}" for name, text in tally.items()] + [""]
    if not rows:
        return [*out, "Every valid instance was grasped and placed.", ""]

    def esc(text: str) -> str:
        return text.replace("|", "\\|")

    out += ["| " + " | ".join(FAILURE_HEADERS) + " |", "|" + "---|" * len(FAILURE_HEADERS)]
    out += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return [*out, ""]


def failures_html(outcomes: Mapping[str, Sequence[InstanceOutcome]], names: Mapping[int, str]) -> list[str]:
    """The HTML of the failure section (none when no pipeline has outcomes)."""
    esc = html.escape
    rows, tally = failure_rows(outcomes, names)
    if not tally:
        return []
    out = ['<h2 id="failures">Grasp and placement failures</h2>', f"<p>{esc(_FAILURES_INTRO)}</p>", "<ul>"]
    out += [f"<li>{esc(name)}: {esc(text)}</li>" for name, text in tally.items()] + ["</ul>"]
    if not rows:
        return [*out, "<p>Every valid instance was grasped and placed.</p>"]
    out.append('<div class="scroll"><table id="failures-table"><thead><tr>')
    out += [f"<th>{esc(h)}</th>" for h in FAILURE_HEADERS] + ["</tr></thead><tbody>"]
    for row in rows:
        cells = "".join(f"<td>{esc(c)}</td>" for c in row[:3])
        cells += "".join(f'<td class="{"ok" if c.startswith("✓") else "msg"}">{esc(c)}</td>' for c in row[3:])
        out.append(f"<tr>{cells}</tr>")
    out.append("</tbody></table></div>")
    return out
