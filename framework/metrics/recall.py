"""BOP19-style evaluation of pose estimates: errors, matching, recall and average recall (AR).

Reproduces bop_toolkit's ``scripts/eval_bop19_pose.py`` (``eval_calc_errors``, ``eval_calc_scores``,
``pose_matching.match_poses``, ``score.calc_localization_scores``) in SI units and one process:
targets, top-n estimates, errors, valid GT, greedy matching per threshold, recall and AR. The
protocol step by step: ``docs/methods/metrics.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.metrics import pose_errors as pe
from posekit.metrics.eval_types import (
    EvalEstimate,
    EvalImage,
    EvalResult,
    EvalTarget,
    _as_estimate,
    _as_gt,
    _as_image,
    _as_target,
)
from posekit.metrics.symmetry import symmetry_transforms
from posekit.types import ObjectModel

__all__ = [
    "BOP19_MSPD_THRESHOLDS_PX",
    "BOP19_MSSD_THRESHOLDS",
    "BOP19_VSD_TAUS",
    "BOP19_VSD_THRESHOLDS",
    "ERROR_TYPES",
    "EvalEstimate",
    "EvalImage",
    "EvalResult",
    "EvalTarget",
    "evaluate_bop19",
    "match_poses",
]

#: VSD misalignment tolerances τ (× diameter), θ correctness thresholds, MSSD (× diameter) and
#: MSPD (px at 640 px image width) thresholds of BOP19: the exact floats of bop_toolkit's
#: ``np.arange(0.05, 0.51, 0.05)`` and ``np.arange(5, 51, 5)``.
BOP19_VSD_TAUS: tuple[float, ...] = pe.BOP19_VSD_TAUS
BOP19_VSD_THRESHOLDS: tuple[float, ...] = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
BOP19_MSSD_THRESHOLDS: tuple[float, ...] = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
BOP19_MSPD_THRESHOLDS_PX: tuple[float, ...] = tuple(float(x) for x in np.arange(5, 51, 5))
ADD_THRESHOLD = 0.1  # × diameter

ERROR_TYPES = ("vsd", "mssd", "mspd", "add", "adi", "ad")
_TARGET_VISIB_MIN = 0.1  # how BOP19 targets are made (instances visible at least 10 %)


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------


def match_poses(errors: Any, valid: Any, thresholds: Sequence[float] | np.ndarray) -> np.ndarray:
    """Greedy matching of bop_toolkit's ``pose_matching.match_poses``, for several thresholds at once.

    Estimates are taken in the given order (sort them by decreasing score first); each is matched
    to the not yet matched valid GT with the smallest error strictly below the threshold (the
    first such GT on ties). NaN and ∞ errors never match.

    Args:
        errors: (E, G) errors of E estimates against G GT instances.
        valid: (G,) bool, which GTs may be matched.
        thresholds: (K,) correctness thresholds.

    Returns:
        (K, E) int: index of the GT matched to each estimate per threshold, -1 for none.
    """
    err = np.asarray(errors, dtype=np.float64)
    if err.ndim != 2:
        raise InputError(f"match_poses: errors must be (E, G), got {err.shape}")
    val = np.asarray(valid, dtype=bool).reshape(-1)
    if val.shape[0] != err.shape[1]:
        raise InputError(f"match_poses: valid has {val.shape[0]} entries for {err.shape[1]} GTs")
    ths = np.asarray(list(thresholds), dtype=np.float64).reshape(-1)
    n_k, (n_e, n_g) = len(ths), err.shape
    matched_gt = np.zeros((n_k, n_g), dtype=bool)
    out = np.full((n_k, n_e), -1, dtype=np.int64)
    rows = np.arange(n_k)
    for e in range(n_e):  # estimates in score order; vectorised over thresholds and GTs
        cand = val[None, :] & ~matched_gt & (err[e][None, :] < ths[:, None])
        if not cand.any():
            continue
        best = np.where(cand, err[e][None, :], np.inf).argmin(axis=1)
        has = cand.any(axis=1)
        matched_gt[rows[has], best[has]] = True
        out[rows[has], e] = best[has]
    return out


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------

_ImKey = tuple[int, int]  # (scene_id, im_id)
_Gt = tuple[int, np.ndarray, float]  # (obj_id, cam_from_obj (4, 4), visib_fract)
_SCORE_NAMES = ("vsd", "mssd", "mspd", "add", "adi", "ad")
_NO_TARGETS = "no valid ground-truth targets (every target object is missing or below visib_gt_min)"


@dataclass
class _Counter:
    """True positives per threshold (and per τ for VSD), total and per object."""

    shape: tuple[int, ...]
    total: np.ndarray = field(init=False)
    per_obj: dict[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.total = np.zeros(self.shape, dtype=np.int64)

    def add(self, obj_id: int, tp: np.ndarray) -> None:
        self.total += tp
        if obj_id not in self.per_obj:
            self.per_obj[obj_id] = np.zeros(self.shape, dtype=np.int64)
        self.per_obj[obj_id] += tp


@dataclass(frozen=True)
class _Protocol:
    """The thresholds and VSD set-up shared by every image."""

    taus: np.ndarray  # (T,) VSD τ, × diameter
    th: dict[str, np.ndarray]  # error type -> (K,) correctness thresholds
    do_vsd: bool
    render_depth: Callable[..., np.ndarray] | None
    vsd_delta: float


@dataclass(frozen=True)
class _Case:
    """One image and target object: its kept estimates and the GT instances of that object."""

    key: _ImKey
    obj_id: int
    model: ObjectModel
    syms: np.ndarray  # (S, 4, 4)
    img: EvalImage
    im_gts: list[_Gt]  # every GT instance of the image
    gt_idx: list[int]  # (G,) those of this object
    P_e: np.ndarray  # (E, 4, 4) kept estimates, by decreasing score
    scores: list[float]  # (E,)


@dataclass(frozen=True)
class _PairErrors:
    """Errors of a case's E estimates against its G GT instances (∞ for far pairs, 1 for VSD)."""

    errs: dict[str, np.ndarray]  # "mssd", "mspd", "add", "adi", "ad": (E, G); "vsd": (E, G, T)
    re_m: np.ndarray  # (E, G) rotation error, degrees
    te_m: np.ndarray  # (E, G) translation error, metres


def _recall(tp: np.ndarray, n: int) -> np.ndarray | None:
    return None if n == 0 else tp / float(n)


def _mean_or_none(tp: np.ndarray, n: int) -> float | None:
    rec = _recall(tp, n)
    return None if rec is None else float(rec.mean())


def _score_attr(name: str) -> str:
    """The :class:`EvalResult` attribute of an error type's score."""
    return {"vsd": "ar_vsd", "mssd": "ar_mssd", "mspd": "ar_mspd"}.get(name, f"{name}_recall")


def _check_options(n_top: int, errors: Sequence[str]) -> set[str]:
    if n_top < -1:
        raise InputError(f"n_top: expected -1 (inst_count), 0 (all) or a positive count, got {n_top}")
    wanted = set(errors)
    unknown = wanted - set(ERROR_TYPES)
    if unknown:
        raise InputError(f"errors: unknown error types {sorted(unknown)}; expected some of {list(ERROR_TYPES)}")
    return wanted


def _read_images(images: Iterable[Any]) -> tuple[dict[_ImKey, EvalImage], dict[_ImKey, list[_Gt]]]:
    """The images by (scene_id, im_id), and their GT instances in BOP order."""
    imgs: dict[_ImKey, EvalImage] = {}
    gts: dict[_ImKey, list[_Gt]] = {}
    for k, raw in enumerate(images):
        img = _as_image(k, raw)
        key = (int(img.scene_id), int(img.im_id))
        if key in imgs:
            raise InputError(f"images[{k}]: duplicate image scene_id={key[0]} im_id={key[1]}")
        imgs[key] = img
        gts[key] = [_as_gt(f"images[{k}].gts[{g}]", gt) for g, gt in enumerate(img.gts)]
    return imgs, gts


def _read_targets(
    targets: Iterable[Any] | None,
    imgs: dict[_ImKey, EvalImage],
    gts: dict[_ImKey, list[_Gt]],
    models: Mapping[int, ObjectModel],
) -> dict[_ImKey, dict[int, int]]:
    """Image -> {target obj_id: inst_count}: as given, or derived from the GT as BOP19's are made."""
    tgt: dict[_ImKey, dict[int, int]] = {}
    if targets is None:
        for key, im_gts in gts.items():
            for obj_id, _, visib in im_gts:
                if visib >= _TARGET_VISIB_MIN:
                    tgt.setdefault(key, {}).setdefault(obj_id, 0)
                    tgt[key][obj_id] += 1
    else:
        for k, raw_target in enumerate(targets):
            t = _as_target(k, raw_target)
            key = (t.scene_id, t.im_id)
            if key not in imgs:
                raise InputError(f"targets[{k}]: image scene_id={key[0]} im_id={key[1]} is not among the images")
            tgt.setdefault(key, {})[t.obj_id] = t.inst_count
    for key, objs in tgt.items():
        for obj_id in objs:
            if obj_id not in models:
                raise InputError(f"target scene_id={key[0]} im_id={key[1]}: no model for obj_id {obj_id}")
    return tgt


def _valid_mask(im_gts: list[_Gt], objs: dict[int, int], visib_gt_min: float) -> np.ndarray:
    """(G,) bool: the image's GT instances that may be matched and count as targets."""
    v = np.zeros(len(im_gts), dtype=bool)
    if visib_gt_min >= 0:
        for g, (obj_id, _, visib) in enumerate(im_gts):
            v[g] = obj_id in objs and visib >= visib_gt_min
        return v
    order = sorted(range(len(im_gts)), key=lambda g: im_gts[g][2], reverse=True)
    to_add = dict(objs)
    for g in order:  # the inst_count most visible instances of each target object
        obj_id = im_gts[g][0]
        if to_add.get(obj_id, 0) > 0:
            v[g] = True
            to_add[obj_id] -= 1
    return v


def _count_targets(
    tgt: dict[_ImKey, dict[int, int]], gts: dict[_ImKey, list[_Gt]], valid: dict[_ImKey, np.ndarray], n_top: int
) -> tuple[int, dict[int, int]]:
    """The recall denominators: valid targets in total and per object."""
    n_tars = 0
    obj_tars: dict[int, int] = {}
    for key, objs in tgt.items():
        for obj_id in objs:
            n_valid = int(sum(valid[key][g] for g, gt in enumerate(gts[key]) if gt[0] == obj_id))
            count = min(n_top, n_valid) if n_top > 0 else n_valid
            n_tars += count
            obj_tars[obj_id] = obj_tars.get(obj_id, 0) + count
    return n_tars, obj_tars


def _read_estimates(estimates: Iterable[Any]) -> tuple[dict[tuple[int, int, int], list[tuple[float, np.ndarray]]], int]:
    """(scene_id, im_id, obj_id) -> [(score, cam_from_obj)] in input order, and how many there are."""
    ests: dict[tuple[int, int, int], list[tuple[float, np.ndarray]]] = {}
    n_ests = 0
    for k, raw_est in enumerate(estimates):
        scene_id, im_id, obj_id, score, pose = _as_estimate(k, raw_est)
        ests.setdefault((scene_id, im_id, obj_id), []).append((score, pose))
        n_ests += 1
    return ests, n_ests


def _vsd_renderer(
    wanted: set[str], tgt: dict[_ImKey, dict[int, int]], imgs: dict[_ImKey, EvalImage], reasons: dict[str, str]
) -> tuple[bool, Callable[..., np.ndarray] | None]:
    """Whether VSD can be computed (measured depth and a renderer), and the depth renderer."""
    if "vsd" not in wanted:
        return False, None
    missing = [key for key in tgt if imgs[key].depth is None]
    if missing:
        reasons["ar_vsd"] = (
            f"VSD needs the measured depth; {len(missing)} target image(s) have none, "
            f"e.g. scene_id={missing[0][0]} im_id={missing[0][1]}"
        )
        return False, None
    try:
        from posekit.geometry.render import render_depth
    except ImportError as exc:
        reasons["ar_vsd"] = f"VSD needs posekit.geometry.render.render_depth: {exc}"
        return False, None
    return True, render_depth


def _kept_order(cand: list[tuple[float, np.ndarray]], inst_count: int, n_top: int) -> list[int]:
    """Indices of the estimates kept, by decreasing score (stable): the top n_top (-1: inst_count, 0: all)."""
    order = sorted(range(len(cand)), key=lambda i: cand[i][0], reverse=True)  # stable
    n_keep = inst_count if n_top == -1 else (len(order) if n_top == 0 else n_top)
    return order[: max(0, n_keep)]


def _pair_errors(case: _Case, proto: _Protocol, gt_depth_cache: dict[int, np.ndarray]) -> _PairErrors:
    """Every error of every kept estimate against every GT instance of the case's object."""
    model, syms, img = case.model, case.syms, case.img
    diam, pts, K, width = model.diameter, model.vertices, img.intrinsics.K, img.intrinsics.width
    P_e = case.P_e
    R_e, t_e = P_e[:, :3, :3], P_e[:, :3, 3]
    n_e, n_g = len(P_e), len(case.gt_idx)
    errs = {name: np.full((n_e, n_g), np.inf) for name in ("mssd", "mspd", "add", "adi")}
    errs["vsd"] = np.ones((n_e, n_g, len(proto.taus)))
    re_m = np.full((n_e, n_g), np.inf)
    te_m = np.full((n_e, n_g), np.inf)
    for j, g in enumerate(case.gt_idx):
        P_g = case.im_gts[g][1]
        R_g, t_g = P_g[:3, :3], P_g[:3, 3]
        near = np.linalg.norm(t_e - t_g, axis=1) < diam  # bop_toolkit's spheres_overlap
        if near.any():
            errs["mssd"][near, j] = pe.mssd(R_e[near], t_e[near], R_g, t_g, pts, syms) / diam
            errs["add"][near, j] = pe.add(R_e[near], t_e[near], R_g, t_g, pts) / diam
            errs["adi"][near, j] = pe.adi(R_e[near], t_e[near], R_g, t_g, pts) / diam
        errs["mspd"][:, j] = pe.mspd(R_e, t_e, R_g, t_g, pts, K, syms) * (640.0 / width)
        re_m[:, j] = pe.re_deg(R_e, R_g[None], syms)
        te_m[:, j] = pe.te(t_e, t_g[None])
        if proto.do_vsd:
            _vsd_column(case, proto, g, j, errs["vsd"], gt_depth_cache)
    errs["ad"] = errs["adi"] if model.is_symmetric else errs["add"]
    return _PairErrors(errs, re_m, te_m)


def _vsd_column(
    case: _Case, proto: _Protocol, g: int, j: int, vsd: np.ndarray, gt_depth_cache: dict[int, np.ndarray]
) -> None:
    """Fill ``vsd[:, j]`` (E, T) against GT ``g`` where the bounding spheres' projections overlap."""
    model, img, P_e = case.model, case.img, case.P_e
    P_g = case.im_gts[g][1]
    t_g = P_g[:3, 3]
    overlap = np.array(
        [pe.overlapping_sphere_projections(0.5 * model.diameter, t, t_g) for t in P_e[:, :3, 3]], dtype=bool
    )
    if not overlap.any():
        return
    if g not in gt_depth_cache and proto.render_depth is not None:
        gt_depth_cache[g] = proto.render_depth(model, P_g, img.intrinsics)
    vsd[overlap, j] = pe.vsd_from_poses(
        model,
        P_e[overlap],
        P_g,
        img.depth,
        img.intrinsics,
        delta=proto.vsd_delta,
        taus=proto.taus,
        depth_gt=gt_depth_cache[g],
    )


def _count_matches(
    pair: _PairErrors, valid: np.ndarray, proto: _Protocol, counters: dict[str, _Counter], obj_id: int
) -> None:
    """Match the case's estimates to its valid GTs per threshold (and τ) and add the true positives."""
    errs = pair.errs
    for name in ("mssd", "mspd", "add", "adi", "ad"):
        m = match_poses(errs[name], valid, proto.th[name])
        counters[name].add(obj_id, (m >= 0).sum(axis=1))
    if proto.do_vsd:
        per_tau = [match_poses(errs["vsd"][:, :, k], valid, proto.th["vsd"]) for k in range(len(proto.taus))]
        tp = np.stack([(m >= 0).sum(axis=1) for m in per_tau])
        counters["vsd"].add(obj_id, tp)


def _estimate_record(case: _Case, pair: _PairErrors, e: int, do_vsd: bool) -> dict[str, Any]:
    """Estimate ``e``'s errors against the GT instance with the smallest MSSD (see ``EvalResult``)."""
    rec: dict[str, Any] = {
        "scene_id": case.key[0],
        "im_id": case.key[1],
        "obj_id": case.obj_id,
        "score": case.scores[e],
        "gt_index": None,
    }
    if not case.gt_idx:
        return rec
    errs, diam, pts, syms = pair.errs, case.model.diameter, case.model.vertices, case.syms
    R_e, t_e = case.P_e[:, :3, :3], case.P_e[:, :3, 3]
    width = case.img.intrinsics.width
    j = int(np.argmin(errs["mssd"][e]))
    if not np.isfinite(errs["mssd"][e, j]):  # all a diameter or more away
        j = int(np.argmin(pair.te_m[e]))
    P_g = case.im_gts[case.gt_idx[j]][1]
    near_pair = bool(np.isfinite(errs["mssd"][e, j]))
    # The matching used ∞ for far pairs (as bop_toolkit); report the real errors.
    rec.update(
        gt_index=case.gt_idx[j],
        mssd_m=float(
            errs["mssd"][e, j] * diam if near_pair else pe.mssd(R_e[e], t_e[e], P_g[:3, :3], P_g[:3, 3], pts, syms)
        ),
        mspd_px=float(errs["mspd"][e, j] * width / 640.0),
        add_m=float(errs["add"][e, j] * diam if near_pair else pe.add(R_e[e], t_e[e], P_g[:3, :3], P_g[:3, 3], pts)),
        adi_m=float(errs["adi"][e, j] * diam if near_pair else pe.adi(R_e[e], t_e[e], P_g[:3, :3], P_g[:3, 3], pts)),
        re_deg=float(pair.re_m[e, j]),
        te_m=float(pair.te_m[e, j]),
        box_px=float(pe.box_corner_reprojection_error_px(R_e[e], t_e[e], P_g[:3, :3], P_g[:3, 3], case.img.intrinsics.K,
                                                         case.model.bbox_min, case.model.bbox_size, syms)),
    )  # fmt: skip
    if do_vsd:
        rec["vsd"] = errs["vsd"][e, j].tolist()
    return rec


def _protocol(
    do_vsd: bool,
    render_depth: Callable[..., np.ndarray] | None,
    vsd_delta: float,
    vsd_taus: Sequence[float],
    vsd_thresholds: Sequence[float],
    mssd_thresholds: Sequence[float],
    mspd_thresholds_px: Sequence[float],
    add_threshold: float,
) -> _Protocol:
    th = {
        "vsd": np.asarray(list(vsd_thresholds), dtype=np.float64),
        "mssd": np.asarray(list(mssd_thresholds), dtype=np.float64),
        "mspd": np.asarray(list(mspd_thresholds_px), dtype=np.float64),
        "add": np.asarray([add_threshold]),
        "adi": np.asarray([add_threshold]),
        "ad": np.asarray([add_threshold]),
    }
    return _Protocol(np.asarray(list(vsd_taus), dtype=np.float64), th, do_vsd, render_depth, vsd_delta)


def _evaluate_cases(
    tgt: dict[_ImKey, dict[int, int]],
    imgs: dict[_ImKey, EvalImage],
    gts: dict[_ImKey, list[_Gt]],
    valid: dict[_ImKey, np.ndarray],
    ests: dict[tuple[int, int, int], list[tuple[float, np.ndarray]]],
    models: Mapping[int, ObjectModel],
    proto: _Protocol,
    n_top: int,
    max_sym_disc_step: float,
    result: EvalResult,
) -> dict[str, _Counter]:
    """Errors, matching and true positives of every image and target object; fills the per-estimate records."""
    counters = {
        "vsd": _Counter((len(proto.taus), len(proto.th["vsd"]))),
        **{name: _Counter((len(proto.th[name]),)) for name in ("mssd", "mspd", "add", "adi", "ad")},
    }
    syms_cache: dict[int, np.ndarray] = {}
    for key, objs in tgt.items():
        gt_depth_cache: dict[int, np.ndarray] = {}
        for obj_id, inst_count in objs.items():
            model = models[obj_id]
            if obj_id not in syms_cache:
                syms_cache[obj_id] = symmetry_transforms(model, max_sym_disc_step)
            cand = ests.get((key[0], key[1], obj_id), [])
            order = _kept_order(cand, inst_count, n_top)
            if not order:
                continue
            result.n_estimates_used += len(order)
            gt_idx = [g for g, gt in enumerate(gts[key]) if gt[0] == obj_id]
            P_e = np.stack([cand[i][1] for i in order])
            scores = [cand[i][0] for i in order]
            case = _Case(key, obj_id, model, syms_cache[obj_id], imgs[key], gts[key], gt_idx, P_e, scores)
            pair = _pair_errors(case, proto, gt_depth_cache)
            _count_matches(pair, valid[key][gt_idx], proto, counters, obj_id)
            for e in range(len(order)):
                rec = _estimate_record(case, pair, e, proto.do_vsd)
                if rec["gt_index"] is not None:
                    rec["gt_valid"] = bool(valid[key][rec["gt_index"]])  # a target (visible enough), or not
                result.per_estimate.append(rec)
    return counters


def _fill_recalls(result: EvalResult, counters: dict[str, _Counter], n_tars: int, computed: dict[str, bool]) -> None:
    """Recall per threshold, TP/FP counts and the mean recall of each error type."""
    for name in _SCORE_NAMES:
        attr = _score_attr(name)
        if not computed[name]:
            result.recalls[name] = None
            result.tp_counts[name] = result.fp_counts[name] = None
            result.reasons.setdefault(attr, f"{name} was not requested")
            continue
        rec_arr = _recall(counters[name].total, n_tars)
        result.recalls[name] = None if rec_arr is None else rec_arr.tolist()
        result.tp_counts[name] = counters[name].total.tolist()
        result.fp_counts[name] = (result.n_estimates_used - counters[name].total).tolist()
        setattr(result, attr, _mean_or_none(counters[name].total, n_tars))
        if rec_arr is None:
            result.reasons[attr] = _NO_TARGETS


def _assemble_ar(result: EvalResult) -> None:
    """AR = mean(AR_VSD, AR_MSSD, AR_MSPD), or the reason it is None."""
    parts = {"ar_vsd": result.ar_vsd, "ar_mssd": result.ar_mssd, "ar_mspd": result.ar_mspd}
    defined = [p for p in parts.values() if p is not None]
    if len(defined) == len(parts):
        result.ar = float(np.mean(defined))
    else:
        absent = [name for name, p in parts.items() if p is None]
        result.reasons["ar"] = "AR needs " + ", ".join(
            f"{name} ({result.reasons.get(name, 'not computed')})" for name in absent
        )


def _per_object_scores(
    obj_tars: dict[int, int], counters: dict[str, _Counter], computed: dict[str, bool]
) -> dict[int, dict[str, Any]]:
    """obj_id -> its targets, mean recalls and AR."""
    out: dict[int, dict[str, Any]] = {}
    for obj_id in sorted(obj_tars):
        n = obj_tars[obj_id]
        row: dict[str, Any] = {"n_targets": n}
        for name in _SCORE_NAMES:
            tp = counters[name].per_obj.get(obj_id, np.zeros(counters[name].shape, dtype=np.int64))
            row[_score_attr(name)] = _mean_or_none(tp, n) if computed[name] else None
        obj_parts = [row["ar_vsd"], row["ar_mssd"], row["ar_mspd"]]
        row["ar"] = float(np.mean(obj_parts)) if all(p is not None for p in obj_parts) else None
        out[obj_id] = row
    return out


def evaluate_bop19(
    images: Iterable[EvalImage | Mapping[str, Any]],
    estimates: Iterable[EvalEstimate | Mapping[str, Any]],
    models: Mapping[int, ObjectModel],
    *,
    targets: Iterable[EvalTarget | Mapping[str, Any]] | None = None,
    visib_gt_min: float = 0.1,
    n_top: int = -1,
    errors: Sequence[str] = ERROR_TYPES,
    vsd_delta: float = 0.015,
    vsd_taus: Sequence[float] = BOP19_VSD_TAUS,
    vsd_thresholds: Sequence[float] = BOP19_VSD_THRESHOLDS,
    mssd_thresholds: Sequence[float] = BOP19_MSSD_THRESHOLDS,
    mspd_thresholds_px: Sequence[float] = BOP19_MSPD_THRESHOLDS_PX,
    add_threshold: float = ADD_THRESHOLD,
    max_sym_disc_step: float = 0.01,
) -> EvalResult:
    """Evaluate pose estimates with the BOP19 protocol (step by step in ``docs/methods/metrics.md``).

    Args:
        images: the test images with their GT (:class:`EvalImage` or mappings of its fields).
        estimates: the pose estimates (:class:`EvalEstimate` or mappings with scene_id, im_id,
            obj_id, score, cam_from_obj).
        models: obj_id -> model (vertices, diameter and symmetries in metres).
        targets: ``test_targets_bop19.json`` entries (:class:`EvalTarget` or mappings), or None to
            derive them from the GT.
        visib_gt_min: minimum visible fraction of a valid GT; < 0 = the ``inst_count`` most
            visible instances are valid.
        n_top: estimates kept per image and object: -1 = inst_count (BOP19), 0 = all, k = top k.
        errors: which of "vsd", "mssd", "mspd", "add", "adi", "ad" to compute. AR needs the first
            three.
        vsd_delta: VSD visibility tolerance, metres (BOP: 15 mm).
        vsd_taus, vsd_thresholds: VSD τ (× diameter) and θ.
        mssd_thresholds: × diameter. mspd_thresholds_px: px at a 640 px wide image.
        add_threshold: × diameter, for ADD, ADI and AD.
        max_sym_disc_step: discretisation of continuous symmetries (BOP: 0.01).

    Returns:
        The scores, counts and per-estimate errors.

    Raises:
        InputError: malformed input, an estimate or GT object without a model, duplicate images.
    """
    wanted = _check_options(n_top, errors)
    result = EvalResult()
    imgs, gts = _read_images(images)
    tgt = _read_targets(targets, imgs, gts, models)
    valid = {key: _valid_mask(gts[key], objs, visib_gt_min) for key, objs in tgt.items()}
    result.n_gt = sum(len(gts[key]) for key in tgt)
    n_tars, obj_tars = _count_targets(tgt, gts, valid, n_top)
    result.n_targets = n_tars
    ests, result.n_estimates = _read_estimates(estimates)
    do_vsd, render_depth = _vsd_renderer(wanted, tgt, imgs, result.reasons)
    proto = _protocol(
        do_vsd, render_depth, vsd_delta, vsd_taus, vsd_thresholds, mssd_thresholds, mspd_thresholds_px, add_threshold
    )
    counters = _evaluate_cases(tgt, imgs, gts, valid, ests, models, proto, n_top, max_sym_disc_step, result)

    result.thresholds = {
        "vsd_taus": proto.taus.tolist(),
        "vsd": proto.th["vsd"].tolist(),
        "mssd": proto.th["mssd"].tolist(),
        "mspd": proto.th["mspd"].tolist(),
        "add": proto.th["add"].tolist(),
    }
    computed = {name: name in wanted and (name != "vsd" or do_vsd) for name in _SCORE_NAMES}
    _fill_recalls(result, counters, n_tars, computed)
    _assemble_ar(result)
    result.per_object = _per_object_scores(obj_tars, counters, computed)
    return result
