"""Paper 000, Fig. 8: centroid error against the number N of start directions, Fibonacci vs Randomized.

Run ``.venv/bin/python benchmarks/exp_fig8.py`` (about 3–6 minutes on 2 shared cores; ``--quick``:
20 random trials). Writes ``benchmarks/results/fig8.json`` and ``fig8.png`` and prints the numbers.

Paper 000 §IV-B plots, for one LINEMOD RGB-D scene, the centroid error (mm) of the pose found by
the Fibonacci multi-start (deterministic: one value per N) and by the Randomized multi-start (100
trials: mean, min, max and the ±1σ band clamped at 0) for N directions, and reports that
Fibonacci beats the Randomized mean at every N and is sub-millimetre from N = 20.

**Cases** (one frame each, fixed sensor noise; only the starts change):

* ``cup_mug`` (the non-symmetric object): the library's 12 cm mug standing on the floor, seen
  from 0.7 m at 35° elevation with its handle on the image's right, turned 30° towards the
  camera. Why the mug and not ``tool_yellow``: the mug is compact like LINEMOD's objects and its
  box-centre initialisation lands within ~2–3 cm of the centre, so the comparison is about the
  starts. The 31 cm hammer's initialisation is 5–15 cm off (measured for eight yaws: the
  estimator's centroid shift is half the box extent along the ray *for its guessed
  orientation*, and the roll about the up axis is a guess), outside the δd = 5 cm basin whatever
  the starts are. Without a symmetry the refiner adds ``roll_samples = 4`` rolls per direction,
  so both methods run 4·N starts (posekit's default; the paper does not say how many rolls).
* ``cup_noodle``: the paper's object, in Table II's *side-bottom* view (upside down, 45°), where
  the single start converges upside down, so the starts matter. Symmetric: N starts.

**Pipeline**: oracle box + mask → ``estimators.bbox_center`` → ``refiners.multistart_icp``
(``base: refiners.projective_icp``, ``n: N``, ``starts: fibonacci`` or ``random``; defaults
otherwise, as ``pipelines/paper000_*_icp.yaml``). The single start and every level of every trial
run as *one* batch through the refiner's kernel (``projective_icp_batch``) with the refiner's own
pruning and choice (:func:`choose_batched`); a self-check compares the Fibonacci value and
random trial 0 against ``MultiStartICP.refine``. Random trial t draws its rotations as the
refiner seeded with t does; the model samples stay those of seed 0, so only the starts vary.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from _paper000_common import (
    PRESET,
    Case,
    jsonable,
    load_object,
    oracle_detection,
    render_case,
    world_from_obj_resting,
)

from posekit.metrics.pose_errors import centroid_error
from posekit.plugins.estimators.bbox_center import BBoxCenterEstimator
from posekit.plugins.refiners.multistart_icp import MultiStartICP, select_start
from posekit.registration import IcpBatchResult, projective_icp_batch
from posekit.types import ObjectModel, PoseHypothesis

RESULTS = Path(__file__).resolve().parent / "results"
N_VALUES = (1, 2, 4, 8, 12, 16, 20, 24, 32)
MAX_BATCH = 3000  # hypotheses per coarse-level batch (memory: ~0.1 GB)


def mug_world_from_obj(model: ObjectModel, camera_azimuth_deg: float, turn_deg: float) -> np.ndarray:
    """The mug standing, its handle towards the image's right, turned ``turn_deg`` towards the camera."""
    radial = np.hypot(model.vertices[:, 0], model.vertices[:, 1])
    tip = model.vertices[np.argmax(radial)]
    handle_azimuth_obj = math.degrees(math.atan2(tip[1], tip[0]))
    az = math.radians(camera_azimuth_deg)
    to_cam = np.array([math.cos(az), math.sin(az)])
    right = np.array([to_cam[1], -to_cam[0]])  # the image's right, seen from the camera
    t = math.radians(turn_deg)
    handle = math.cos(t) * right + math.sin(t) * to_cam
    yaw = math.degrees(math.atan2(handle[1], handle[0])) - handle_azimuth_obj
    return world_from_obj_resting(model, "standing", axis_azimuth_deg=yaw)


def make_cases() -> dict[str, tuple[Case, str]]:
    """name -> (case, description)."""
    mug = load_object("cup_mug")
    cup = load_object("cup_noodle")
    mug_case = render_case(
        mug,
        mug_world_from_obj(mug, 200.0, 30.0),
        elevation_deg=35.0,
        azimuth_deg=200.0,
        distance_m=0.7,
        noise_seed=0,
    )
    cup_case = render_case(
        cup,
        world_from_obj_resting(cup, "upside_down"),
        elevation_deg=45.0,
        azimuth_deg=60.0,
        distance_m=0.8,
        noise_seed=0,
    )
    return {
        "cup_mug": (mug_case, "mug standing, handle right and 30° towards the camera, 35° elevation, 0.7 m"),
        "cup_noodle": (cup_case, "noodle cup upside down (Table II side-bottom), 45° elevation, 0.8 m"),
    }


def choose_batched(
    stage: MultiStartICP, case: Case, hyp: PoseHypothesis, rotation_sets: list[np.ndarray]
) -> list[np.ndarray]:
    """The pose ``stage.refine`` would choose for each set of start rotations (S_i, 3, 3), batched.

    Mirrors ``MultiStartICP._refine_projective`` with ``speculative`` and ``include_initial``
    (the defaults): the single start rides first in every trial's group; each step of the refiner's
    ``level_schedule`` runs all the groups as one kernel call, then each group is pruned by the
    refiner's ``_best``; the final
    choice is the refiner's ``select_start`` with its explained shares. Returns (4, 4) per set.
    """
    p = stage.params
    model = case.model
    pts, nrm = stage.base.model_samples(model)
    init = np.asarray(hyp.cam_from_obj)[None]
    starts = [stage.place_starts(case.frame, hyp, model, rots) for rots in rotation_sets]
    scene = stage.scene_for(case.frame, model, hyp, np.concatenate(starts))  # one window over every set's starts
    assert scene is not None
    run = functools.partial(projective_icp_batch, scene, None, None, pts, nrm, model=model)
    current = [np.concatenate([init, s]) for s in starts]
    parts: list[IcpBatchResult] = []
    for lvl, params, n_keep in stage.level_schedule():
        sizes = [len(c) for c in current]
        res = run(np.concatenate(current), params=params, run_levels=[lvl])
        bounds = np.cumsum([0, *sizes])
        parts = [res.take(np.arange(bounds[i], bounds[i + 1])) for i in range(len(current))]
        if n_keep is None:
            break
        current = []
        for part in parts:
            rest = stage.survivors(part.take(np.arange(1, len(part))), n_keep)
            current.append(part.cam_from_obj[np.concatenate([[0], rest + 1])])
    chosen = []
    for part in parts:
        e0, r0 = float(part.error[0]), float(part.inlier_ratio[0])
        if math.isfinite(e0) and e0 <= p.delta_e and r0 >= stage.guard:
            chosen.append(part.cam_from_obj[0])
            continue
        explained = stage._explained(scene, model, part.cam_from_obj, hyp)
        best, _ = select_start(
            part.error, part.inlier_ratio, stage.guard, p.relative_inlier_fraction, explained, p.relative_explained
        )
        chosen.append(part.cam_from_obj[best])
    return chosen


def centroid_mm(case: Case, cam_from_obj: np.ndarray) -> float:
    gt = case.cam_from_obj_gt
    est = np.asarray(cam_from_obj)
    return float(centroid_error(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], case.model.center)) * 1e3


def run_case(case: Case, trials: int, n_values: tuple[int, ...], extra: dict[str, Any]) -> dict[str, Any]:
    models = {case.model.obj_id: case.model}
    (hyp,) = BBoxCenterEstimator().estimate(frame=case.frame, detections=[oracle_detection(case)], models=models)
    base_params = {"base": "refiners.projective_icp", "starts": "fibonacci", **extra}
    out: dict[str, Any] = {"init_centroid_mm": centroid_mm(case, hyp.cam_from_obj), "N": list(n_values)}
    fib_vals, rnd_vals, seconds = [], [], []
    for n in n_values:
        t0 = time.perf_counter()
        fib_stage = MultiStartICP({**base_params, "n": n}, seed=0)
        fib_rots = fib_stage.start_rotations(case.model, case.frame, 0)
        rnd_rots = [
            MultiStartICP({**base_params, "n": n, "starts": "random"}, seed=t).start_rotations(
                case.model, case.frame, 0
            )
            for t in range(trials)
        ]
        per_group = len(fib_rots) + 1
        chunk = max(1, MAX_BATCH // per_group)
        sets = [fib_rots, *rnd_rots]
        poses = []
        for i in range(0, len(sets), chunk):
            poses += choose_batched(fib_stage, case, hyp, sets[i : i + chunk])
        errors = [centroid_mm(case, pose) for pose in poses]
        fib_vals.append(errors[0])
        rnd_vals.append(errors[1:])
        seconds.append(time.perf_counter() - t0)
        r = np.asarray(errors[1:])
        print(
            f"  N={n:2d} starts={len(fib_rots):3d}  Fibonacci {errors[0]:7.2f} mm   Randomized mean {r.mean():7.2f} "
            f"± {r.std():6.2f}  min {r.min():6.2f}  max {r.max():6.2f}   ({seconds[-1]:.1f} s)",
            flush=True,
        )
    rnd = np.asarray(rnd_vals)
    out.update(
        {
            "starts_per_N": [
                len(MultiStartICP({**base_params, "n": n}).start_rotations(case.model, case.frame, 0)) for n in n_values
            ],
            "fibonacci_mm": fib_vals,
            "random_mean_mm": rnd.mean(axis=1).tolist(),
            "random_std_mm": rnd.std(axis=1).tolist(),
            "random_min_mm": rnd.min(axis=1).tolist(),
            "random_max_mm": rnd.max(axis=1).tolist(),
            "random_median_mm": np.median(rnd, axis=1).tolist(),
            "random_trials_mm": np.round(rnd, 3).tolist(),
            "seconds_per_N": seconds,
        }
    )
    return out


def self_check(case: Case, n: int, extra: dict[str, Any]) -> dict[str, float]:
    """|batched − MultiStartICP.refine| of the chosen pose (translation, mm) for Fibonacci and random trial 0."""
    models = {case.model.obj_id: case.model}
    (hyp,) = BBoxCenterEstimator().estimate(frame=case.frame, detections=[oracle_detection(case)], models=models)
    out = {}
    for kind in ("fibonacci", "random"):
        stage = MultiStartICP({"base": "refiners.projective_icp", "starts": kind, "n": n, **extra}, seed=0)
        (ref,) = stage.refine(frame=case.frame, hypotheses=[hyp], models=models)
        (mine,) = choose_batched(stage, case, hyp, [stage.start_rotations(case.model, case.frame, 0)])
        out[kind] = float(np.abs(ref.cam_from_obj - mine).max())
    return out


def plot(results: dict[str, Any], path: Path, trials: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.4), squeeze=False)
    for ax, (name, res) in zip(axes[0], results.items(), strict=True):
        n = np.asarray(res["N"])
        mean, std = np.asarray(res["random_mean_mm"]), np.asarray(res["random_std_mm"])
        ax.fill_between(
            n,
            np.maximum(mean - std, 0.0),
            mean + std,
            color="lightblue",
            alpha=0.6,
            label="Randomized ±1σ (clamped at 0)",
        )
        ax.plot(n, mean, "-o", color="tab:blue", label=f"Randomized mean ({trials} trials)")
        ax.plot(n, res["random_min_mm"], ":", color="tab:blue", label="Randomized min / max")
        ax.plot(n, res["random_max_mm"], ":", color="tab:blue")
        ax.plot(n, res["fibonacci_mm"], "-s", color="tab:red", label="Fibonacci")
        ax.axhline(1.0, color="grey", lw=0.8, ls="--", label="1 mm")
        ax.set_xlabel("number of directions N")
        ax.set_ylabel("centroid error (mm)")
        ax.set_title(f"{name}: {res['description']}", fontsize=9)
        ax.set_xticks(n)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Paper 000 Fig. 8 reproduction — {PRESET.name} synthetic depth, box-centre init", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100, help="random trials per N")
    parser.add_argument("--quick", action="store_true", help="20 random trials")
    parser.add_argument("--cases", nargs="+", default=["cup_mug", "cup_noodle"])
    parser.add_argument("--multistart-params", type=json.loads, default={}, help="JSON overrides of the multi-start")
    parser.add_argument("--out", type=Path, default=RESULTS, help="output folder")
    parser.add_argument("--tag", default="", help="suffix of the output files (fig8<tag>.json/png)")
    args = parser.parse_args()
    trials = 20 if args.quick else args.trials
    t0 = time.perf_counter()
    cases = make_cases()
    results: dict[str, Any] = {}
    for name in args.cases:
        case, description = cases[name]
        check = self_check(case, 24, args.multistart_params)
        print(
            f"{name}: {description}; self-check |batched − refine| = "
            + ", ".join(f"{k} {v:.1e}" for k, v in check.items()),
            flush=True,
        )
        res = run_case(case, trials, N_VALUES, args.multistart_params)
        res.update({"description": description, "self_check_max_abs_diff": check})
        results[name] = res
    lines = [
        "| case | N | starts | Fibonacci (mm) | Randomized mean ± σ (mm) | min | max | Fib < mean |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, res in results.items():
        for i, n in enumerate(res["N"]):
            fib, mean = res["fibonacci_mm"][i], res["random_mean_mm"][i]
            lines.append(
                f"| {name} | {n} | {res['starts_per_N'][i]} | {fib:.2f} | {mean:.2f} ± {res['random_std_mm'][i]:.2f} | "
                f"{res['random_min_mm'][i]:.2f} | {res['random_max_mm'][i]:.2f} | {'yes' if fib < mean else 'no'} |"
            )
    md = "\n".join(lines) + "\n"
    print("\n" + md)
    args.out.mkdir(parents=True, exist_ok=True)
    payload = {
        "experiment": "paper 000 Fig. 8",
        "camera": PRESET.name,
        "trials": trials,
        "multistart_params": args.multistart_params,
        "cases": results,
        "seconds_total": time.perf_counter() - t0,
    }
    (args.out / f"fig8{args.tag}.json").write_text(json.dumps(jsonable(payload), indent=1) + "\n")
    (args.out / f"fig8{args.tag}.md").write_text(md)
    plot(results, args.out / f"fig8{args.tag}.png", trials)
    print(f"wrote {args.out}/fig8{args.tag}.json, .md and .png ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
