"""``posekit annotate visual-hull``: boxes for every view of an image set from the boxes of a few (paper 001 §V-A)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from posekit.cli.annotate import annotate_app
from posekit.cli.app import err_console, out_console
from posekit.errors import ConfigError

HULL_HELP = (
    "Boxes for every image of IMAGES_DIR from boxes drawn in about 10 of them (paper 001 §V-A).\n\n"
    "The board (ChArUco by default, as posekit calibrate reads it) gives each image's camera pose. "
    "Step 1, without --boxes: picks --views images by farthest-point sampling of the camera positions and "
    "writes OUT/boxes.json listing them with empty (null) boxes. Fill each with \\[x0, y0, x1, y1], the "
    "top-left and bottom-right pixel corners of the object's box (at least 3). Step 2, with --boxes: carves "
    "the boxes' visual hull on a --voxel-mm grid and projects it into every image; writes images/, labels/ "
    "(YOLO txt), annotations/ (COCO JSON), dataset.yaml and classes.json (the layout of posekit synth-detection), "
    "hull.ply (board frame, metres), cameras.json and summary.json into OUT."
)


def _warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/] {message}", highlight=False)


@annotate_app.command("visual-hull", help=HULL_HELP)
def visual_hull_cmd(
    images_dir: Annotated[Path, typer.Argument(metavar="IMAGES_DIR", help="folder of images (.png, .jpg, ...)")],
    intrinsics: Annotated[
        Path, typer.Option(help="camera intrinsics JSON (BOP camera.json: fx, fy, cx, cy, width, height)")
    ],
    out: Annotated[Path, typer.Option(help="output folder (step 1: boxes.json; step 2: the dataset)")],
    boxes: Annotated[Path | None, typer.Option(help="the filled boxes.json of step 1 (omit for step 1)")] = None,
    board: Annotated[str, typer.Option(help="charuco or chessboard (a chessboard must be wholly visible)")] = "charuco",
    board_size: Annotated[str, typer.Option(help="COLSxROWS in squares")] = "7x5",
    square_mm: Annotated[float, typer.Option(help="square side in mm")] = 25.0,
    marker_mm: Annotated[float | None, typer.Option(help="ArUco marker side in mm (charuco)")] = None,
    dictionary: Annotated[str, typer.Option(help="ArUco dictionary (charuco)")] = "DICT_5X5_100",
    views: Annotated[int, typer.Option(min=3, max=100, help="views to box (paper 001 §V-A: about 10)")] = 10,
    voxel_mm: Annotated[float, typer.Option(min=0.1, max=100.0, help="voxel side of the hull, mm")] = 2.0,
    obj_id: Annotated[int, typer.Option(min=1, max=1_000_000, help="the object's obj_id in the labels")] = 1,
    name: Annotated[str, typer.Option(help="the object's class name")] = "object",
    val_every: Annotated[
        int, typer.Option(min=0, max=1000, help="every N-th image goes to val (paper 001: 9:1 -> 10; 0: none)")
    ] = 10,
) -> None:
    from rich.progress import Progress

    from posekit.annotate import hull as ah
    from posekit.geometry import calibration as calib

    if board not in ("chessboard", "charuco"):
        raise ConfigError(f"unknown board {board!r} (expected charuco or chessboard)", field="--board")
    if board == "charuco" and marker_mm is None:
        raise ConfigError("a ChArUco board needs the marker side", field="--marker-mm")
    spec = calib.BoardSpec.parse(board, board_size, square_mm, marker_mm, dictionary)
    camera = calib.read_intrinsics(intrinsics)
    if camera.distortion is not None and any(abs(float(v)) > 0 for v in camera.distortion):
        _warn("the hull uses a pinhole camera: lens distortion is ignored (undistort the images for exact boxes)")
    images = calib.list_images(images_dir)
    if not images:
        raise ConfigError(f"no images ({', '.join(calib.IMAGE_SUFFIXES)}) in the folder", file=str(images_dir))
    need = views if boxes is None else ah.MIN_BOXED
    with Progress(disable=not err_console.is_terminal, console=err_console) as bar:
        task = bar.add_task("board poses", total=len(images))
        cameras = ah.board_cameras(
            images, spec, camera, min_views=need, progress=lambda done, total: bar.update(task, completed=done)
        )
    for skipped in cameras.skipped:
        _warn(f"board not found, skipped {images_dir / skipped}")
    if boxes is None:
        _pick(cameras, views, out, images_dir, intrinsics)
        return
    user_boxes = ah.read_boxes(boxes, cameras)
    if len(user_boxes) < 8:
        _warn(f"{len(user_boxes)} boxed views: paper 001 §V-A boxes 8-10 spread around the object")
    result = ah.annotate_views(cameras, user_boxes, spec, voxel_m=voxel_mm / 1000.0)
    extra = {"board": spec.to_dict(), "images_dir": str(images_dir), "boxes_file": str(boxes), "name": name,
             "obj_id": obj_id}  # fmt: skip
    summary = ah.write_hull_dataset(out, cameras, result, obj_id=obj_id, name=name, val_every=val_every, extra=extra)
    if summary["reprojected_iou_min"] < 0.8:
        worst = min(summary["reprojected_iou"], key=summary["reprojected_iou"].get)
        _warn(f"the hull's box in {worst} covers only IoU {summary['reprojected_iou_min']:.2f} of the drawn box: "
              "a box may be wrong or the board pose off")  # fmt: skip
    out_console.print(
        f"hull of {summary['hull_voxels']} voxels ({summary['hull_volume_cm3']:.1f} cm³) from "
        f"{len(user_boxes)} boxed views; boxes for {summary['labelled']} of {summary['board_found']} images "
        f"({summary['train']} train, {summary['val']} val)",
        highlight=False,
    )
    out_console.print(f"wrote {out}", highlight=False)


def _pick(cameras: object, views: int, out: Path, images_dir: Path, intrinsics: Path) -> None:
    """Step 1: the views to box, into OUT/boxes.json, and the command for step 2."""
    from posekit.annotate import hull as ah

    assert isinstance(cameras, ah.BoardCameras)
    names = ah.pick_views(cameras, views)
    size = (cameras.intrinsics.width, cameras.intrinsics.height)
    template = ah.write_boxes_template(out / "boxes.json", names, size)
    ah.write_cameras(out / "cameras.json", cameras)
    out_console.print(f"box the object in these {len(names)} images: {', '.join(names)}", highlight=False)
    out_console.print(
        f"fill {template} with [x0, y0, x1, y1] per image, then run: posekit annotate visual-hull {images_dir} "
        f"--intrinsics {intrinsics} --boxes {template} --out {out} (and the same board options)",
        highlight=False,
        markup=False,
    )
