"""The ``posekit`` command line.

Exit codes: 0 ok, 2 bad input or config (with a ``file: node: field: message`` line), 1 an
internal error. Long work shows a progress bar on a terminal and stays quiet when piped.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from posekit.errors import ConfigError, PosekitError

app = typer.Typer(
    name="posekit",
    help="6-DoF pose estimation and grasping pipelines for robot pick-and-place.",
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    pretty_exceptions_enable=False,
)
# Piped output gets a wide console so that tables keep every column (a terminal uses its own width).
err_console = Console(stderr=True, width=None if sys.stderr.isatty() else 200)
out_console = Console(width=None if sys.stdout.isatty() else 200)

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        out_console.print(f"posekit {version('posekit')}", highlight=False)
        raise typer.Exit(EXIT_OK)


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_print_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """6-DoF pose estimation and grasping pipelines for robot pick-and-place."""


def _registry() -> Any:
    from posekit.registry import get_registry

    registry = get_registry()
    for problem in registry.load_errors:
        err_console.print(f"[yellow]warning:[/] plugin package not loaded: {problem}", highlight=False)
    return registry


# ---------------------------------------------------------------------------------------------
# plugins
# ---------------------------------------------------------------------------------------------


@app.command("plugins")
def plugins_cmd(
    stage: Annotated[
        str | None, typer.Option(help="only this stage: detector, estimator, refiner, grasper, selector")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False,
) -> None:
    """List the registered methods with their stage, paper, needs and params."""
    from posekit.stages import STAGE_KINDS

    if stage is not None and stage not in STAGE_KINDS:
        stage = stage.rstrip("s") if stage.rstrip("s") in STAGE_KINDS else stage
        if stage not in STAGE_KINDS:
            raise ConfigError(f"unknown stage {stage!r} (expected one of {', '.join(STAGE_KINDS)})", field="--stage")
    registry = _registry()
    methods = registry.describe(stage)
    if as_json:
        payload = {
            "methods": methods,
            "load_errors": [{"distribution": e.distribution, "error": e.message} for e in registry.load_errors],
        }
        sys.stdout.write(json.dumps(payload, indent=2) + "\n")
        return
    table = Table(title="posekit methods", show_lines=False)
    for col in ("name", "stage", "paper", "requires", "params (defaults)", "from", "summary"):
        table.add_column(col, overflow="fold")
    for m in methods:
        defaults = ", ".join(f"{k}={v}" for k, v in m["defaults"].items())
        table.add_row(
            m["name"], m["stage"], m["paper"] or "-", ",".join(m["requires"]) or "-", defaults or "-",
            m["distribution"], m["summary"],
        )  # fmt: skip
    out_console.print(table)


# ---------------------------------------------------------------------------------------------
# validate
# ---------------------------------------------------------------------------------------------


@app.command("validate")
def validate_cmd(
    pipelines: Annotated[list[Path], typer.Argument(metavar="PIPELINE.yaml", help="pipeline YAML files")],
) -> None:
    """Check pipeline files: YAML, methods, params, keys, cycles, edge types, and that every node builds."""
    from posekit.config import check_pipeline, read_yaml
    from posekit.runner import Pipeline

    registry = _registry()
    failed = False
    for path in pipelines:
        try:
            data = read_yaml(path)
            spec, problems = check_pipeline(data, registry, file=str(path))
            if spec is not None and not problems:
                Pipeline(spec, registry)  # a node whose params name a missing file fails here, not at frame 1
        except ConfigError as err:
            problems = err.problems
        except PosekitError as err:
            problems = [err]
        for problem in problems:
            err_console.print(str(problem), highlight=False, markup=False, soft_wrap=True)
        if problems:
            failed = True
        else:
            out_console.print(f"{path}: ok ({len(data['nodes'])} nodes)", highlight=False)
    if failed:
        raise typer.Exit(EXIT_INPUT)


# ---------------------------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------------------------


EXTRINSICS_HELP = (
    "base_from_cam JSON (posekit calibrate's output) given to every frame: poses (base_from_obj) and grasps "
    "(base_from_gripper) are then also reported in the robot base frame"
)


def _extrinsics(path: Path | None) -> Any:
    if path is None:
        return None
    from posekit.geometry.calibration import read_extrinsics_json

    return read_extrinsics_json(path)


@app.command("run")
def run_cmd(
    pipeline: Annotated[Path, typer.Argument(metavar="PIPELINE.yaml", help="pipeline YAML")],
    dataset: Annotated[Path, typer.Option(help="BOP dataset root (scenewise layout)")],
    out: Annotated[Path, typer.Option(help="output folder")],
    split: Annotated[str, typer.Option(help="split: test, val, train_pbr")] = "test",
    split_type: Annotated[str | None, typer.Option(help="split type, e.g. primesense")] = None,
    models: Annotated[Path | None, typer.Option(help="models folder (default: DATASET/models)")] = None,
    frame_timeout: Annotated[
        float | None, typer.Option(help="per-frame limit in seconds; frames then run in a worker process")
    ] = None,
    limit: Annotated[int | None, typer.Option(help="run only the first N frames")] = None,
    targets_only: Annotated[bool, typer.Option(help="only frames listed in test_targets_bop19.json")] = False,
    extrinsics: Annotated[Path | None, typer.Option(help=EXTRINSICS_HELP)] = None,
) -> None:
    """Run one pipeline over a dataset: predictions.jsonl, a BOP results CSV and the effective config."""
    from posekit.harness.run import run_pipeline_on_dataset

    registry = _registry()
    summary = run_pipeline_on_dataset(
        pipeline,
        dataset_root=dataset,
        out_dir=out,
        split=split,
        split_type=split_type,
        models_dir=models,
        frame_timeout_s=frame_timeout,
        limit=limit,
        targets_only=targets_only,
        registry=registry,
        progress=err_console.is_terminal,
        base_from_cam=_extrinsics(extrinsics),
    )
    table = Table(title=f"{summary.pipeline} on {dataset}")
    table.add_column("node")
    table.add_column("median ms", justify="right")
    table.add_column("errors", justify="right")
    for node, ms in summary.node_median_ms.items():
        table.add_row(node, f"{ms:.1f}", str(summary.node_errors.get(node, 0)))
    out_console.print(table)
    out_console.print(
        f"{summary.frames} frames, {summary.frames_with_errors} with errors; wrote {summary.csv_path}",
        highlight=False,
    )


# ---------------------------------------------------------------------------------------------
# synth
# ---------------------------------------------------------------------------------------------


@app.command("synth")
def synth_cmd(
    scenario: Annotated[
        str, typer.Argument(metavar="SCENARIO", help="retail-fallen, tools-table, brake-plates, tableware, ...")
    ],
    out: Annotated[Path, typer.Option(help="output dataset root (BOP layout)")],
    scenes: Annotated[int, typer.Option(min=1, help="number of scenes")] = 1,
    frames: Annotated[int, typer.Option(min=1, help="frames per scene")] = 5,
    seed: Annotated[int, typer.Option(help="random seed: the same seed gives the same bytes")] = 0,
    objects: Annotated[int | None, typer.Option(min=1, help="objects per scene (scenario default if unset)")] = None,
    occlusion: Annotated[float | None, typer.Option(min=0, max=1, help="clutter and occluders, 0..1")] = None,
    noise: Annotated[float, typer.Option(min=0, help="sensor noise scale: 0 clean, 1 the camera preset")] = 1.0,
    mesh: Annotated[list[Path] | None, typer.Option(help="user meshes to place (repeatable)")] = None,
    width: Annotated[int | None, typer.Option(min=16, help="image width (scenario camera if unset)")] = None,
    height: Annotated[int | None, typer.Option(min=16, help="image height")] = None,
    workers: Annotated[int, typer.Option(min=1, help="worker processes (whole scenes each; same bytes)")] = 1,
) -> None:
    """Render a synthetic BOP-format RGB-D dataset of one of the papers' scenarios."""
    from rich.progress import Progress

    from posekit.datasets.synth import generate

    with Progress(disable=not err_console.is_terminal, console=err_console) as bar:
        task = bar.add_task(f"synth {scenario}", total=scenes * frames)
        root = generate(
            scenario, out, scenes=scenes, frames=frames, seed=seed, objects=objects, occlusion=occlusion, noise=noise,
            meshes=tuple(mesh or ()), width=width, height=height, workers=workers,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )  # fmt: skip
    out_console.print(f"wrote {scenes * frames} frames of {scenario} to {root}", highlight=False)


# ---------------------------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------------------------

DEMO_PIPELINES = ("paper000_fibonacci_icp", "paper000_single_icp", "baseline_open3d_icp")


def pipeline_path(name: str) -> Path:
    """A shipped pipeline file by name (the repository's pipelines/, or the copy inside the package)."""
    from importlib import resources

    path = Path(str(resources.files("posekit").joinpath("pipelines", f"{name}.yaml")))
    if not path.exists():
        raise ConfigError(f"no shipped pipeline {name!r}", file=str(path))
    return path


@app.command("demo")
def demo_cmd(
    out: Annotated[Path, typer.Option(help="output folder")] = Path("demo-out"),
    frames: Annotated[int, typer.Option(min=1, help="frames to synthesise")] = 4,
    workers: Annotated[int, typer.Option(min=1, help="parallel workers")] = 2,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
) -> None:
    """The main job on an embedded default: synthesise fallen noodle cups, compare three pipelines."""
    from posekit.datasets.synth import generate
    from posekit.harness.bench import run_bench

    data = out / "retailfallen"
    out_console.print(f"[bold]1/2[/] synthesising {frames} frames of retail-fallen (paper 000) into {data}")
    generate("retail-fallen", data, scenes=1, frames=frames, seed=seed)
    out_console.print(f"[bold]2/2[/] benchmarking {', '.join(DEMO_PIPELINES)}")
    result = run_bench(
        [pipeline_path(n) for n in DEMO_PIPELINES], dataset_root=data, out_dir=out / "bench", workers=workers,
        registry=_registry(), progress=err_console.is_terminal,
    )  # fmt: skip
    _print_metrics(result.metrics)
    for path in [out / "bench" / "metrics.json", *result.reports]:
        out_console.print(f"wrote {path}", highlight=False)


# ---------------------------------------------------------------------------------------------
# models-info
# ---------------------------------------------------------------------------------------------


@app.command("models-info")
def models_info_cmd(
    models: Annotated[
        Path, typer.Argument(metavar="MODELS", help="a BOP models/ folder, a folder of meshes or one mesh file")
    ],
    out: Annotated[Path | None, typer.Option(help="where to write models_info.json (default: stdout)")] = None,
    units: Annotated[str, typer.Option(help="mesh units: auto, m, mm or cm")] = "auto",
    detect_symmetries: Annotated[
        bool, typer.Option("--detect-symmetries", help="find discrete and continuous symmetries numerically")
    ] = False,
) -> None:
    """Compute BOP models_info (diameter, box, symmetries) for object models, in millimetres."""
    from dataclasses import replace

    from posekit.datasets.models import compute_models_info, format_bop_json, load_models
    from posekit.datasets.models import detect_symmetries as find_symmetries

    if units not in ("auto", "m", "mm", "cm"):
        raise ConfigError(f"unknown units {units!r} (expected auto, m, mm or cm)", field="--units")
    loaded = load_models(models, units=units)  # type: ignore[arg-type]
    info = {}
    for obj_id, model in sorted(loaded.items()):
        if detect_symmetries:
            discrete, continuous = find_symmetries(model)
            model = replace(model, symmetries_discrete=tuple(discrete), symmetries_continuous=tuple(continuous))
            found = f"{len(discrete)} discrete, {len(continuous)} continuous"
            err_console.print(f"obj {obj_id} ({model.name}): {found} symmetries", highlight=False)
        info[str(obj_id)] = compute_models_info(model, relative_to=out.parent if out else None)
    text = format_bop_json(info)
    if out is None:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text if text.endswith("\n") else text + "\n")
        out_console.print(f"wrote {out} ({len(info)} models)", highlight=False)


# ---------------------------------------------------------------------------------------------
# calibrate
# ---------------------------------------------------------------------------------------------


CALIBRATE_HELP = (
    "Hand-eye calibration from board images and robot poses: writes base_from_cam.json.\n\n"
    "Detects the board in every image of IMAGES_DIR, solves PnP for cam_from_board, runs cv2.calibrateHandEye "
    "with the robot's base_from_tool of each image and (by default) refines both transforms on the corner "
    "reprojection error of all views. eye-to-hand (camera fixed, board on the tool, as in paper 002 §3.1) gives "
    "base_from_cam; eye-in-hand (camera on the tool) gives tool_from_cam. --board-size counts squares (paper "
    "002's plate: 7x5 squares of 25 mm).\n\n"
    "The output JSON holds the 4x4 transform in metres (key base_from_cam or tool_from_cam), the constant board "
    "transform, the residuals (its spread over the views in mm and degrees; the reprojection error in px), the "
    "method and the views. --apply-to DATASET writes base_from_cam into that BOP dataset's scene_camera.json "
    "(cam_R_w2c, cam_t_w2c), so that posekit run and posekit bench report grasps in the robot base frame.\n\n"
)

ROBOT_POSES_HELP = (  # the format read by posekit.geometry.calibration.read_robot_poses
    "Robot poses file (.json, .yaml/.yml or .csv): one base_from_tool per image, keyed by the image's file name "
    "(or its stem).\n\n"
    "JSON/YAML: a mapping image -> entry (optionally under a top-level 'poses' key); an entry is one of:\n"
    "- a 4x4 matrix (a list of 4 rows, metres), or {'base_from_tool': 4x4 matrix};\n"
    "- {'x_mm', 'y_mm', 'z_mm', 'rx_deg', 'ry_deg', 'rz_deg'}: the tool position in mm and its orientation as "
    "Euler angles in degrees (see --euler);\n"
    "- {'joints_deg': six angles j1..j6}: Stäubli TX2-60L joint angles, through the DH model of paper 002 "
    "(posekit.geometry.kinematics.TX2_60L).\n\n"
    "CSV: a header with 'image' and either x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg or j1_deg,...,j6_deg.\n\n"
    "Euler angles default to 'xyz': extrinsic rotations about the base's x, then y, then z, "
    "R = Rz(rz) Ry(ry) Rx(rx), the roll-pitch-yaw of paper 002 eq. (4); 'XYZ' is intrinsic x, y', z'' "
    "(R = Rx Ry Rz), as some robot controllers report; any scipy sequence works."
)


@app.command("calibrate", help=CALIBRATE_HELP + ROBOT_POSES_HELP)
def calibrate_cmd(
    images_dir: Annotated[
        Path, typer.Argument(metavar="IMAGES_DIR", help="folder of board images (.png, .jpg, ...), one per robot pose")
    ],
    robot_poses: Annotated[Path, typer.Option(help="robot poses per image: .json, .yaml or .csv (format below)")],
    intrinsics: Annotated[
        Path, typer.Option(help="camera intrinsics JSON (BOP camera.json: fx, fy, cx, cy, width, height)")
    ],
    board: Annotated[str, typer.Option(help="chessboard or charuco")] = "chessboard",
    board_size: Annotated[str, typer.Option(help="COLSxROWS in squares (paper 002: 7x5)")] = "7x5",
    square_mm: Annotated[float, typer.Option(help="square side in mm (paper 002: 25)")] = 25.0,
    marker_mm: Annotated[float | None, typer.Option(help="ArUco marker side in mm (charuco)")] = None,
    dictionary: Annotated[str, typer.Option(help="ArUco dictionary (charuco)")] = "DICT_5X5_100",
    mode: Annotated[
        str, typer.Option(help="eye-to-hand (camera fixed) or eye-in-hand (camera on the tool)")
    ] = "eye-to-hand",
    method: Annotated[str, typer.Option(help="TSAI, PARK, HORAUD, ANDREFF or DANIILIDIS")] = "PARK",
    refine: Annotated[bool, typer.Option(help="refine on the reprojection error of all views")] = True,
    euler: Annotated[
        str, typer.Option(help="Euler sequence of rx, ry, rz (scipy; xyz = extrinsic roll-pitch-yaw)")
    ] = "xyz",
    skip_undetected: Annotated[bool, typer.Option(help="drop images without the board instead of failing")] = False,
    apply_to: Annotated[
        list[Path] | None, typer.Option(help="BOP dataset to write base_from_cam into (repeatable; eye-to-hand)")
    ] = None,
    split: Annotated[str, typer.Option(help="split of the --apply-to datasets")] = "test",
    out: Annotated[Path, typer.Option(help="output JSON")] = Path("base_from_cam.json"),
) -> None:
    from posekit.geometry import calibration as calib

    if board not in ("chessboard", "charuco"):
        raise ConfigError(f"unknown board {board!r} (expected chessboard or charuco)", field="--board")
    if mode not in ("eye-to-hand", "eye-in-hand"):
        raise ConfigError(f"unknown mode {mode!r} (expected eye-to-hand or eye-in-hand)", field="--mode")
    if method.upper() not in calib.HAND_EYE_METHODS:
        raise ConfigError(f"unknown method {method!r} (expected {', '.join(calib.HAND_EYE_METHODS)})", field="--method")
    if apply_to and mode != "eye-to-hand":
        raise ConfigError(
            "an eye-in-hand camera moves with the tool: its base_from_cam changes per frame", field="--apply-to"
        )
    if board == "charuco" and marker_mm is None:
        raise ConfigError("a ChArUco board needs the marker side", field="--marker-mm")
    for root in apply_to or ():
        if not (root / split).is_dir():
            raise ConfigError(f"no {split}/ folder in the dataset", file=str(root), field="--apply-to")
    spec = calib.BoardSpec.parse(board, board_size, square_mm, marker_mm, dictionary)
    camera = calib.read_intrinsics(intrinsics)
    poses = calib.read_robot_poses(robot_poses, euler=euler)
    images = calib.list_images(images_dir)
    if not images:
        raise ConfigError(f"no images ({', '.join(calib.IMAGE_SUFFIXES)}) in the folder", file=str(images_dir))
    result, skipped = calib.calibrate_from_images(
        images, poses, spec, camera, mode=mode, method=method, refine=refine,  # type: ignore[arg-type]
        skip_undetected=skip_undetected, poses_path=str(robot_poses),
    )  # fmt: skip
    for name in skipped:
        err_console.print(f"[yellow]warning:[/] board not found, skipped {name}", highlight=False)
    extra = {
        "board": spec.to_dict(),
        "images_dir": str(images_dir),
        "robot_poses": str(robot_poses),
        "intrinsics": camera.to_dict(),
        "euler": euler,
        "skipped_images": skipped,
    }
    calib.write_calibration_json(out, result, extra)

    table = Table(title=f"{result.transform_name} ({result.mode}, {result.method}, {len(result.names)} views)")
    for col in ("", "x", "y", "z", "t (m)"):
        table.add_column(col, justify="right")
    for i, axis in enumerate("xyz"):
        table.add_row(axis, *(f"{v:+.6f}" for v in result.transform[i, :3]), f"{result.transform[i, 3]:+.5f}")
    out_console.print(table)
    res = result.summary()
    out_console.print(
        f"residuals of {result.board_transform_name}: rms {res['rms_mm']:.3f} mm / {res['rms_deg']:.4f}°, "
        f"max {res['max_mm']:.3f} mm / {res['max_deg']:.4f}°; reprojection rms "
        f"{res.get('reprojection_rms_px', float('nan')):.3f} px",
        highlight=False,
    )
    if result.flipped:
        out_console.print(
            f"symmetric board: corner order turned by 180° in {', '.join(result.flipped)}", highlight=False
        )
    out_console.print(f"wrote {out}", highlight=False)
    if apply_to:
        from posekit.datasets.bop import write_extrinsics

        for root in apply_to:
            files = write_extrinsics(root, result.transform, split=split)
            out_console.print(f"wrote base_from_cam into {len(files)} scene_camera.json of {root}", highlight=False)


# ---------------------------------------------------------------------------------------------
# bench and eval
# ---------------------------------------------------------------------------------------------


#: Rows of the results table: (label, short column header, how to read the value).
_METRIC_ROWS: tuple[tuple[str, str, str], ...] = (
    ("AR", "AR", "AR"),
    ("AR_VSD", "VSD", "AR_VSD"),
    ("AR_MSSD", "MSSD", "AR_MSSD"),
    ("AR_MSPD", "MSPD", "AR_MSPD"),
    ("ADD-S", "ADD-S", "add_s_recall"),
    ("te median (mm)", "te mm", "te_mm_median"),
    ("re median (°)", "re °", "re_deg_median"),
    ("grasp success", "grasp", "grasp_success_rate"),
    ("placement success", "place", "placement_success_rate"),
    ("ms / frame", "ms/frame", "time_ms.frame_median"),
    ("ms / object", "ms/obj", "time_ms.object_median"),
    ("frames with errors", "errors", "errors"),
    ("frames w/o results", "no result", "frames_without_results"),
)


def _metric_text(entry: dict[str, Any], key: str) -> str | None:
    """One metric of a pipeline's metrics.json entry as table text; None when it is null."""
    import math

    if key.startswith("time_ms."):
        value = (entry.get("time_ms") or {}).get(key.split(".", 1)[1])
    else:
        value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    if key in ("errors", "frames_without_results"):
        frames = entry.get("frames")
        return f"{int(value)} of {int(frames)}" if isinstance(frames, int) else str(int(value))
    if key.startswith("time_ms."):
        return f"{value:.0f}" if value >= 100 else f"{value:.1f}" if value >= 1 else f"{value:.2f}"
    if key in ("te_mm_median", "re_deg_median"):
        return f"{value:.2f}" if value < 10 else f"{value:.1f}"
    return f"{value:.3f}"


def _wrap_name(name: str, width: int) -> str:
    """``name`` on lines of at most ``width`` cells, broken after ``_``, ``-``, ``.`` or a space."""
    import re

    lines: list[str] = []
    for token in re.findall(r"[^_\-. ]*[_\-. ]+|[^_\-. ]+$", name) or [name]:
        while len(token) > width:  # a token longer than the column: fold it
            if lines and len(lines[-1]) < width:
                room = width - len(lines[-1])
                lines[-1] += token[:room]
                token = token[room:]
            else:
                lines.append(token[:width])
                token = token[width:]
        if lines and len(lines[-1]) + len(token.rstrip()) <= width:
            lines[-1] += token
        elif token:
            lines.append(token)
    return "\n".join(line.rstrip() for line in lines)


def _longest_part(name: str) -> int:
    """Width of the longest piece :func:`_wrap_name` keeps on one line (a word and its separator)."""
    return max(len(line) for line in _wrap_name(name, 1 << 16).replace("_", "_\n").split("\n"))


def _print_metrics(metrics: dict[str, Any], console: Console | None = None) -> None:
    """The results table, readable at any terminal width (80 columns included).

    One row per pipeline when that fits the console; otherwise the metrics run down the side and
    each pipeline is a column headed by its full name (wrapped at ``_``), in as many tables as
    needed. A null value shows "–" with a numbered note giving the reason from metrics.json.
    """
    from rich import box
    from rich.text import Text

    from posekit.harness.report import null_reason

    console = console or out_console
    pipelines: dict[str, dict[str, Any]] = dict(metrics.get("pipelines") or {})
    rows = [r for r in _METRIC_ROWS if r[2] != "frames_without_results"]
    if any("frames_without_results" in e for e in pipelines.values()):
        rows.append(_METRIC_ROWS[-1])
    notes: list[str] = []

    def cell(entry: dict[str, Any], key: str) -> str:
        text = _metric_text(entry, key)
        if text is not None:
            return text
        why = null_reason(entry, key.split(".")[-1] if key.startswith("time_ms.") else key, "not computed")
        if why not in notes:
            notes.append(why)
        return f"–[{notes.index(why) + 1}]"

    values = {name: [cell(e, key) for _, _, key in rows] for name, e in pipelines.items()}
    title = f"{metrics.get('dataset', '?')} ({metrics.get('frames', '?')} frames)"
    width = console.width
    # one row per pipeline: name + every column, with rich's padding (2) and borders (1 each)
    heads = [h for _, h, _ in rows]
    col_w = [max([len(h)] + [len(v[j]) for v in values.values()]) for j, h in enumerate(heads)]
    name_w = max([len("pipeline")] + [len(n) for n in pipelines])
    if name_w + sum(col_w) + 3 * (len(col_w) + 1) + 1 <= width:
        table = Table(title=title, box=box.HEAVY_HEAD)
        table.add_column("pipeline", no_wrap=True)
        for h in heads:
            table.add_column(h, justify="right", no_wrap=True)
        for name, vals in values.items():
            table.add_row(Text(name), *vals)
        console.print(table)
    else:
        label_w = max(len(label) for label, _, _ in rows)
        names = list(pipelines)
        while names:
            # as many pipelines per table as fit, each column wide enough for its values
            for k in range(len(names), 0, -1):
                cw = (width - (label_w + 3) - 1) // k - 3
                need = [max([len(v) for v in values[n]] + [_longest_part(n)]) for n in names[:k]]
                if k == 1 or cw >= max(need):
                    break
            chunk, names = names[:k], names[k:]
            table = Table(title=title, box=box.HEAVY_HEAD)
            table.add_column("", no_wrap=True)
            for n in chunk:
                # the narrowest wrap with as few lines as the column allows: balanced lines
                n_lines = _wrap_name(n, max(cw, 1)).count("\n")
                w = next(w for w in range(1, max(cw, 1) + 1) if _wrap_name(n, w).count("\n") <= n_lines)
                header = Text(_wrap_name(n, w), justify="center")
                table.add_column(header, justify="right", overflow="fold")
            for j, (label, _, _) in enumerate(rows):
                table.add_row(label, *(values[n][j] for n in chunk))
            console.print(table)
            title = f"{title.split(' (cont')[0]} (continued)"
    for i, why in enumerate(notes, 1):
        console.print(f"[{i}] {why}", highlight=False, markup=False, soft_wrap=False)


@app.command("bench")
def bench_cmd(
    pipelines: Annotated[list[Path], typer.Argument(metavar="PIPELINE.yaml", help="pipeline YAML files")],
    dataset: Annotated[Path, typer.Option(help="BOP dataset root")],
    out: Annotated[Path, typer.Option(help="output folder")],
    workers: Annotated[int, typer.Option(min=1, help="parallel worker processes (or Ray actors)")] = 1,
    executor: Annotated[str, typer.Option(help="local or ray")] = "local",
    resume: Annotated[bool, typer.Option(help="keep the frames already done in OUT and run the rest")] = False,
    frame_timeout: Annotated[float | None, typer.Option(help="per-frame limit in seconds")] = None,
    ray_address: Annotated[str | None, typer.Option(help="Ray cluster address (default: start a local Ray)")] = None,
    split: Annotated[str, typer.Option(help="split: test, val, train_pbr")] = "test",
    split_type: Annotated[str | None, typer.Option(help="split type, e.g. primesense")] = None,
    limit: Annotated[int | None, typer.Option(help="only the first N frames")] = None,
    report: Annotated[bool, typer.Option(help="write report.md, report.html and plots")] = True,
    extrinsics: Annotated[Path | None, typer.Option(help=EXTRINSICS_HELP)] = None,
) -> None:
    """Run and evaluate several pipelines on the same frames; write metrics.json and the reports."""
    from posekit.harness.bench import run_bench

    result = run_bench(
        pipelines, dataset_root=dataset, out_dir=out, split=split, split_type=split_type, workers=workers,
        executor=executor, resume=resume, frame_timeout_s=frame_timeout, ray_address=ray_address, limit=limit,
        registry=_registry(), progress=err_console.is_terminal, reports=report,
        base_from_cam=_extrinsics(extrinsics),
    )  # fmt: skip
    _print_metrics(result.metrics)
    written = ", ".join(str(p) for p in [out / "metrics.json", *result.reports])
    out_console.print(f"wrote {written}", highlight=False)


@app.command("eval")
def eval_cmd(
    results: Annotated[Path, typer.Argument(metavar="RESULTS.csv", help="BOP results CSV (METHOD_DATASET-SPLIT.csv)")],
    dataset: Annotated[Path, typer.Option(help="BOP dataset root")],
    out: Annotated[Path, typer.Option(help="output folder for metrics.json")],
    split: Annotated[str, typer.Option(help="split: test, val, train_pbr")] = "test",
    split_type: Annotated[str | None, typer.Option(help="split type, e.g. primesense")] = None,
) -> None:
    """Evaluate a BOP results CSV against a dataset's ground truth: writes metrics.json."""
    from posekit.harness.eval_csv import csv_warnings, evaluate_csv

    metrics = evaluate_csv(results, dataset_root=dataset, out_dir=out, split=split, split_type=split_type)
    _print_metrics(metrics)
    for line in csv_warnings(metrics):
        err_console.print(f"warning: {line}", highlight=False, markup=False, soft_wrap=True)
    out_console.print(f"wrote {out / 'metrics.json'}", highlight=False)


# ---------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------


def _click_exception_types() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """(UsageError, ClickException) classes of every click in use: typer >= 0.29 carries its own copy."""
    import importlib

    usage: list[type] = []
    click_base: list[type] = []
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        usage.append(module.UsageError)
        click_base.append(module.ClickException)
    return tuple(usage), tuple(click_base)


def _is_usage_error(err: BaseException, usage_types: tuple[type, ...]) -> bool:
    """A click-style usage error, also from a click copy this module does not know (duck-typed)."""
    if isinstance(err, usage_types):
        return True
    names = {cls.__name__ for cls in type(err).__mro__}
    return "UsageError" in names and callable(getattr(err, "show", None))


def main(argv: list[str] | None = None) -> int:
    """Console entry point mapping errors to exit codes (2: bad input/config or usage, 1: internal)."""
    try:
        rc = app(args=argv, prog_name="posekit", standalone_mode=False)
    except PosekitError as err:
        for line in str(err).splitlines() or [type(err).__name__]:
            err_console.print(f"error: {line}" if line == str(err).splitlines()[0] else line,
                              highlight=False, markup=False, soft_wrap=True)  # fmt: skip
        return EXIT_INPUT
    except typer.Exit as exit_:
        return int(exit_.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        err_console.print("aborted")
        return 130
    except Exception as err:
        usage_types, click_types = _click_exception_types()
        if _is_usage_error(err, usage_types):
            err.show()  # type: ignore[attr-defined]
            return EXIT_INPUT
        if isinstance(err, click_types):
            err.show()  # type: ignore[attr-defined]
            return int(getattr(err, "exit_code", EXIT_INTERNAL))
        err_console.print_exception(show_locals=False)
        err_console.print(f"internal error: {type(err).__name__}: {err}", highlight=False, markup=False)
        return EXIT_INTERNAL
    return rc if isinstance(rc, int) else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
