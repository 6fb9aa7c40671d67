"""Paper 000's N = 24 Fibonacci multi-start: projective ICP vs Open3D ICP vs KISS-ICP in the same wrapper.

Run with ``.venv/bin/python benchmarks/bench_icp.py`` (``--help`` for the options; ``--profile``
adds a cProfile summary of the projective variant). For every object and frame, the three bases
run inside ``refiners.multistart_icp`` (``starts: fibonacci, n: 24``, default rolls) from the same
starts and the same input hypothesis: the ground-truth position moved by 5–10 mm (a box-centre
initialisation) and a random orientation, so the multi-start has to find the rotation. Frames
are 640×480 (f = 600 px) renders of the object 0.45–0.6 m away in front of a wall, with Gaussian
depth noise (σ = 1 mm by default).

The table shows, per object and base, the median over frames of the per-call time (each the
median of ``--repeats`` calls; wall-clock, and the process CPU time, which other jobs on the shared
cores inflate less; the process is set up as a bench worker unless ``--no-worker-setup``), the
ratio to the projective variant measured in the same process, and two
success rates: ADD-S < 0.1 × diameter, and te < 5 mm with re < 5° (for the object with a
symmetry axis, re is the angle between the axes).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import statistics
import time
from dataclasses import dataclass

import numpy as np
import trimesh

from posekit.datasets.models import sample_points
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import make_transform, random_rotations, rotation_angle_deg
from posekit.metrics.pose_errors import adi
from posekit.plugins.refiners.multistart_icp import MultiStartICP
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, ObjectModel, PoseHypothesis
from posekit.worker import tune_worker_process

INTR = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)
BASES = ("refiners.projective_icp", "refiners.open3d_icp", "refiners.kiss_icp")
SHORT = {"refiners.projective_icp": "projective (ours)", "refiners.open3d_icp": "open3d", "refiners.kiss_icp": "kiss"}


def l_bracket() -> ObjectModel:
    a, b, t, d = 0.10, 0.07, 0.03, 0.04
    outline = np.array([[0, 0], [a, 0], [a, t], [t, t], [t, b], [0, b]], float)
    mesh = trimesh.creation.extrude_triangulation(outline, np.array([[3, 4, 5], [3, 5, 0], [3, 0, 1], [3, 1, 2]]), d)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.fix_normals()
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, name="l_bracket")


def box_handle() -> ObjectModel:
    body = trimesh.creation.box(extents=(0.07, 0.07, 0.09))
    handle = trimesh.creation.box(extents=(0.025, 0.015, 0.06))
    handle.apply_translation((0.046, 0.0, 0.012))  # off-centre: no proper symmetry
    mesh = trimesh.util.concatenate([body, handle])
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return ObjectModel.from_arrays(2, mesh.vertices, mesh.faces, name="box_handle")


def cup() -> ObjectModel:
    """A truncated cone (the paper's 'close to a cylinder despite a slight slope'), symmetric about z."""
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.10, sections=48)
    v = mesh.vertices.copy()
    v[:, :2] *= np.where(v[:, 2:3] < 0, 0.75, 1.0)  # narrower at the bottom
    sym = ({"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)},)
    return ObjectModel.from_arrays(3, v, mesh.faces, name="cup", symmetries_continuous=sym)


@dataclass
class Case:
    frame: Frame
    hypothesis: PoseHypothesis
    gt: np.ndarray


WALL = (np.array([[-2, -2, 0.75], [2, -2, 0.75], [2, 2, 0.75], [-2, 2, 0.75]], float), np.array([[0, 1, 2], [0, 2, 3]]))


def make_case(model: ObjectModel, index: int, noise_m: float) -> Case:
    rng = np.random.default_rng([model.obj_id, index])
    rot = random_rotations(1, rng)[0]
    centre = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.45, 0.6)])
    gt = make_transform(rot, centre - rot @ model.center)
    out = render_scene(INTR, [(model, gt)], background=[WALL])
    depth = np.where(out.depth > 0, out.depth + rng.normal(0, noise_m, out.depth.shape), 0).astype(np.float32)
    visible = out.instance == 0
    ys, xs = np.nonzero(visible)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1.0])
    det = Detection(obj_id=model.obj_id, score=1.0, bbox_xyxy=box, mask=visible)
    offset = rng.normal(size=3)
    init_t_centre = centre + offset / np.linalg.norm(offset) * rng.uniform(0.005, 0.010)
    init_rot = random_rotations(1, rng)[0]
    init = make_transform(init_rot, init_t_centre - init_rot @ model.center)
    frame = Frame(rgb=None, depth=depth, intrinsics=INTR, frame_id=FrameId(model.obj_id, index))
    return Case(frame, PoseHypothesis(obj_id=model.obj_id, cam_from_obj=init, detection=det), gt)


def errors(model: ObjectModel, est: np.ndarray, gt: np.ndarray, points: np.ndarray) -> tuple[float, float, float]:
    """(ADD-S / diameter, te mm, re deg — between the symmetry axes when there is one)."""
    adds = float(adi(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], points)) / model.diameter
    te = float(np.linalg.norm(est[:3, :3] @ model.center + est[:3, 3] - gt[:3, :3] @ model.center - gt[:3, 3])) * 1e3
    if model.symmetries_continuous:
        axis = model.symmetries_continuous[0]["axis"]
        cos = float(np.clip((est[:3, :3] @ axis) @ (gt[:3, :3] @ axis), -1, 1))
        re = float(np.degrees(np.arccos(cos)))
    else:
        re = float(rotation_angle_deg(est[:3, :3], gt[:3, :3]))
    return adds, te, re


def timed(
    stage: MultiStartICP, case: Case, models: dict[int, ObjectModel], repeats: int
) -> tuple[float, float, PoseHypothesis]:
    """Median wall-clock and median process CPU seconds of ``repeats`` calls, and the last result."""
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = stage.refine(frame=case.frame, hypotheses=[case.hypothesis], models=models)[0]
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    assert out is not None
    return statistics.median(times), statistics.median(cpu), out


#: The multi-start without pruning: every start refined through every level.
UNPRUNED = {"keep": 1000, "keep_coarse": 1000, "coarse_prune_after": 0}


def same_pose(a: np.ndarray, b: np.ndarray, model: ObjectModel) -> bool:
    """Within 1 mm (model centre) and 1° (between the symmetry axes when there is one)."""
    ca, cb = a[:3, :3] @ model.center + a[:3, 3], b[:3, :3] @ model.center + b[:3, 3]
    if np.linalg.norm(ca - cb) > 1e-3:
        return False
    if model.symmetries_continuous:
        axis = model.symmetries_continuous[0]["axis"]
        return float((a[:3, :3] @ axis) @ (b[:3, :3] @ axis)) > np.cos(np.radians(1.0))
    return float(rotation_angle_deg(a[:3, :3], b[:3, :3])) < 1.0


def print_agreement(objects: list[ObjectModel], frames: int, noise: float, extra: dict) -> None:
    """How often the pruned multi-start chooses what the unpruned one does, and how often that is right."""
    print(f"\npruned vs unpruned choice, {frames} frames per object (fibonacci, N = 24):\n")
    print("| object | same choice | pruned right (ADD-S < 0.1d) | unpruned right | ms pruned | ms unpruned |")
    print("|---|---|---|---|---|---|")
    total = same_total = 0
    for model in objects:
        models = {model.obj_id: model}
        points, _ = sample_points(model, 2000, 0)
        pruned = MultiStartICP({"base": "refiners.projective_icp", "starts": "fibonacci", "n": 24, **extra})
        full = MultiStartICP({"base": "refiners.projective_icp", "starts": "fibonacci", "n": 24, **extra, **UNPRUNED})
        same = ok_pruned = ok_full = 0
        ms = {"pruned": [], "full": []}
        for i in range(frames):
            case = make_case(model, 100 + i, noise)
            outs = {}
            for name, stage in (("pruned", pruned), ("full", full)):
                t0 = time.process_time()
                outs[name] = stage.refine(frame=case.frame, hypotheses=[case.hypothesis], models=models)[0]
                ms[name].append(1e3 * (time.process_time() - t0))
            same += same_pose(outs["pruned"].cam_from_obj, outs["full"].cam_from_obj, model)
            ok_pruned += errors(model, outs["pruned"].cam_from_obj, case.gt, points)[0] < 0.1
            ok_full += errors(model, outs["full"].cam_from_obj, case.gt, points)[0] < 0.1
        total += frames
        same_total += same
        print(f"| {model.name} | {same / frames:.0%} | {ok_pruned / frames:.0%} | {ok_full / frames:.0%} | "
              f"{statistics.median(ms['pruned']):.0f} | {statistics.median(ms['full']):.0f} |")  # fmt: skip
    print(f"\nall objects: the pruned choice is the unpruned one in {same_total}/{total} = {same_total / total:.0%}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=6, help="frames per object")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per frame (median)")
    parser.add_argument("--noise", type=float, default=0.001, help="depth noise σ, metres")
    parser.add_argument("--bases", nargs="+", default=list(BASES))
    parser.add_argument("--profile", action="store_true", help="cProfile the projective variant")
    parser.add_argument("--icp-params", type=json.loads, default={}, help="JSON params of the projective base")
    parser.add_argument("--multistart-params", type=json.loads, default={}, help="JSON params of the multi-start")
    parser.add_argument(
        "--agreement",
        type=int,
        default=0,
        metavar="FRAMES",
        help="also report, over FRAMES frames per object, how often the pruned choice is the unpruned one",
    )
    parser.add_argument(
        "--no-worker-setup", action="store_true", help="skip the bench workers' thread and allocator set-up"
    )
    args = parser.parse_args()
    if not args.no_worker_setup:
        tune_worker_process()  # as in a bench worker: one BLAS and OpenCV thread, freed arrays kept

    objects = [l_bracket(), box_handle(), cup()]
    rows = []
    for model in objects:
        models = {model.obj_id: model}
        cases = [make_case(model, i, args.noise) for i in range(args.frames)]
        points, _ = sample_points(model, 2000, 0)
        for base in args.bases:
            base_params = args.icp_params if base == "refiners.projective_icp" else {}
            stage = MultiStartICP(
                {"base": base, "base_params": base_params, "starts": "fibonacci", "n": 24, **args.multistart_params}
            )
            stage.refine(frame=cases[0].frame, hypotheses=[cases[0].hypothesis], models=models)  # warm caches
            times, cpu, ok_adds, ok_strict, n_starts = [], [], 0, 0, 0
            for case in cases:
                seconds, cpu_s, out = timed(stage, case, models, args.repeats)
                adds, te, re = errors(model, out.cam_from_obj, case.gt, points)
                times.append(seconds)
                cpu.append(cpu_s)
                ok_adds += adds < 0.1
                ok_strict += te < 5.0 and re < 5.0
                n_starts = out.diagnostics.extra.get("n_starts", 0)
            n = len(cases)
            rows.append(
                (
                    model.name,
                    base,
                    statistics.median(times),
                    statistics.median(cpu),
                    ok_adds / n,
                    ok_strict / n,
                    n_starts,
                )
            )
    ours = {r[0]: r[2] for r in rows if r[1] == "refiners.projective_icp"}
    print(f"\n640×480, depth noise σ = {args.noise * 1e3:.1f} mm, {args.frames} frames per object, "
          f"median of {args.repeats} calls per frame\n")  # fmt: skip
    print("| object | base | starts | ms / object | CPU ms | × ours | ADD-S < 0.1d | te < 5 mm & re < 5° |")
    print("|---|---|---|---|---|---|---|---|")
    for name, base, sec, cpu_s, adds, strict, n_starts in rows:
        ratio = sec / ours[name] if name in ours else float("nan")
        label = SHORT.get(base, base)
        print(
            f"| {name} | {label} | {n_starts} | {sec * 1e3:.1f} | {cpu_s * 1e3:.1f} | {ratio:.1f} | {adds:.0%} | "
            f"{strict:.0%} |"
        )

    if args.agreement:
        print_agreement(objects, args.agreement, args.noise, args.multistart_params)

    if args.profile:
        model = objects[0]
        case = make_case(model, 0, args.noise)
        stage = MultiStartICP({"base": "refiners.projective_icp", "n": 24})
        stage.refine(frame=case.frame, hypotheses=[case.hypothesis], models={1: model})
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(10):
            stage.refine(frame=case.frame, hypotheses=[case.hypothesis], models={1: model})
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(15)
        print("\ncProfile of 10 calls on", model.name, "(sorted by own time):\n" + buf.getvalue())


if __name__ == "__main__":
    main()
