"""``posekit calibrate``: hand-eye calibration from board images and robot poses."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from posekit.cli.app import app, err_console, out_console
from posekit.errors import ConfigError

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

    _check_calibrate_options(board, mode, method, marker_mm, apply_to, split)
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
    _print_calibration(result)
    out_console.print(f"wrote {out}", highlight=False)
    if apply_to:
        from posekit.datasets.bop import write_extrinsics

        for root in apply_to:
            files = write_extrinsics(root, result.transform, split=split)
            out_console.print(f"wrote base_from_cam into {len(files)} scene_camera.json of {root}", highlight=False)


def _check_calibrate_options(
    board: str, mode: str, method: str, marker_mm: float | None, apply_to: list[Path] | None, split: str
) -> None:
    """ConfigError (naming the option) for option values ``posekit calibrate`` cannot use."""
    from posekit.geometry.calibration import HAND_EYE_METHODS

    if board not in ("chessboard", "charuco"):
        raise ConfigError(f"unknown board {board!r} (expected chessboard or charuco)", field="--board")
    if mode not in ("eye-to-hand", "eye-in-hand"):
        raise ConfigError(f"unknown mode {mode!r} (expected eye-to-hand or eye-in-hand)", field="--mode")
    if method.upper() not in HAND_EYE_METHODS:
        raise ConfigError(f"unknown method {method!r} (expected {', '.join(HAND_EYE_METHODS)})", field="--method")
    if apply_to and mode != "eye-to-hand":
        raise ConfigError(
            "an eye-in-hand camera moves with the tool: its base_from_cam changes per frame", field="--apply-to"
        )
    if board == "charuco" and marker_mm is None:
        raise ConfigError("a ChArUco board needs the marker side", field="--marker-mm")
    for root in apply_to or ():
        if not (root / split).is_dir():
            raise ConfigError(f"no {split}/ folder in the dataset", file=str(root), field="--apply-to")


def _print_calibration(result: Any) -> None:
    """The calibrated transform as a table, then its residuals (a ``HandEyeResult``)."""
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
