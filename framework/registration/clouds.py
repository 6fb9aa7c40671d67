"""Point clouds with normals for the global (feature-based) point-cloud registrations.

The PPF and FPFH peers match a model cloud against the scene points of a detection region, with no
initial pose: :func:`detection_region` gives the region's pixels (the mask, else the box; a box over
the whole image is the whole scene), :func:`scene_cloud` the region's depth points averaged on a
voxel grid with PCA normals facing the camera, and :func:`model_cloud` area-uniform surface samples
with their triangles' normals on the same kind of grid.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from posekit.datasets.models import sample_points
from posekit.errors import InputError
from posekit.geometry.camera import backproject
from posekit.geometry.normals import estimate_normals
from posekit.geometry.planes import fit_planes_ransac
from posekit.types import Detection, Frame, ObjectModel

__all__ = [
    "MIN_CLOUD_POINTS",
    "box_mask",
    "detection_region",
    "facing_camera",
    "model_cloud",
    "model_samples",
    "off_dominant_plane",
    "scene_cloud",
    "voxel_average",
]

#: fewest points a cloud needs for PCA normals (and for any 3-point registration)
MIN_CLOUD_POINTS = 3


def box_mask(shape: tuple[int, int], box_xyxy: np.ndarray) -> np.ndarray:
    """(H, W) bool pixels of a pixel-edge box ``(x0, y0, x1, y1)``, clipped to the image."""
    h, w = shape
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    c0, r0 = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.floor(y0), 0, h))
    c1, r1 = int(np.clip(np.ceil(x1), 0, w)), int(np.clip(np.ceil(y1), 0, h))
    mask = np.zeros((h, w), bool)
    mask[r0:r1, c0:c1] = True
    return mask


def detection_region(frame: Frame, detection: Detection) -> tuple[np.ndarray, str]:
    """(H, W) bool pixels of a detection and their kind: 'mask', 'box', or 'scene' (a box over the whole image)."""
    if detection.mask is not None:
        return detection.mask, "mask"
    mask = box_mask(frame.shape, detection.bbox_xyxy)
    return mask, "scene" if mask.all() else "box"


def voxel_average(
    points: np.ndarray, voxel_m: float, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The mean point (and renormalised mean normal) of each occupied voxel, in voxel-key order.

    With ``normals``, points are also split by the dominant axis and sign of their normal (6 bins),
    so that the two faces of a plate thinner than a voxel stay apart instead of cancelling.

    Args:
        points: (N, 3) metres; normals: (N, 3) unit, or None.
        voxel_m: voxel side, metres (> 0).

    Returns:
        points: (V, 3); normals: (V, 3) unit, or None without input normals.
    """
    if not voxel_m > 0:
        raise InputError(f"voxel_average: voxel_m must be > 0 metres, got {voxel_m!r}")
    if len(points) == 0:
        return points.reshape(0, 3), None if normals is None else normals.reshape(0, 3)
    keys = np.floor(points / voxel_m).astype(np.int64)
    if normals is not None:
        axis = np.abs(normals).argmax(axis=1)
        side = np.take_along_axis(normals, axis[:, None], axis=1)[:, 0] > 0
        keys = np.column_stack([keys, 2 * axis + side])
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    mean = np.stack([np.bincount(inverse, points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    if normals is None:
        return mean, None
    summed = np.stack([np.bincount(inverse, normals[:, i]) for i in range(3)], axis=1)
    norm = np.linalg.norm(summed, axis=1, keepdims=True)
    return mean, summed / np.maximum(norm, 1e-12)


def scene_cloud(
    frame: Frame,
    mask: np.ndarray,
    voxel_m: float,
    *,
    normal_neighbours: int,
    max_points: int,
    rng: np.random.Generator,
    drop_plane_m: float = 0.0,
    where: str = "region",
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame scene points of ``mask``, voxel-averaged, with PCA normals facing the camera.

    The normals come from the ``normal_neighbours`` nearest voxel points
    (:func:`~posekit.geometry.normals.estimate_normals`), which averages the depth noise that
    neighbouring-pixel differences would keep; with ``drop_plane_m`` the dominant plane's points
    go first (:func:`off_dominant_plane`); a seeded subset then keeps at most ``max_points``.

    Args:
        frame: the frame (with depth).
        mask: (H, W) bool region.
        voxel_m: voxel side, metres.
        normal_neighbours: neighbours of the PCA, ≥ 3.
        max_points: points kept.
        rng: for the plane fit and the subset.
        drop_plane_m: plane inlier distance, metres; 0 keeps the plane.
        where: names the region in errors (for example "detection 2 (obj 5) mask").

    Returns:
        points: (N, 3) metres; normals: (N, 3) unit with ``n · p < 0``; N = 0 when the plane
        removal left fewer than 3 points.

    Raises:
        InputError: the region has fewer than 3 valid depth pixels.
    """
    assert frame.depth is not None
    raw, _ = backproject(frame.depth, frame.intrinsics, mask)
    if len(raw) < MIN_CLOUD_POINTS:
        raise InputError(
            f"{where}: {len(raw)} valid depth pixel(s) in {int(np.count_nonzero(mask))} region pixels "
            f"(need at least {MIN_CLOUD_POINTS})"
        )
    points, _ = voxel_average(raw, voxel_m)
    if len(points) < MIN_CLOUD_POINTS:  # a region smaller than a voxel: keep its pixels
        points = raw
    if drop_plane_m > 0:
        points = points[off_dominant_plane(points, drop_plane_m, rng)]
        if len(points) < MIN_CLOUD_POINTS:
            return np.zeros((0, 3)), np.zeros((0, 3))
    normals = estimate_normals(points, k=int(min(max(normal_neighbours, 3), len(points))))
    if len(points) > max_points:
        keep = np.sort(rng.choice(len(points), max_points, replace=False))
        points, normals = points[keep], normals[keep]
    return points, normals


def off_dominant_plane(
    points: np.ndarray, distance_m: float, rng: np.random.Generator, min_fraction: float = 0.2
) -> np.ndarray:
    """(N,) bool: the points off the dominant plane (the floor or table a whole scene stands on).

    The plane is a RANSAC fit (:func:`~posekit.geometry.planes.fit_planes_ransac`, 200 triplets)
    holding at least ``min_fraction`` of the points; the points within ``distance_m`` of it are
    on it. Without such a plane every point is off it.

    Args:
        points: (N, 3) camera frame, metres.
    """
    keep = np.ones(len(points), bool)
    if len(points) < MIN_CLOUD_POINTS or not distance_m > 0:
        return keep
    planes = fit_planes_ransac(
        points, rng, max_planes=1, distance_m=distance_m, min_fraction=min_fraction, iterations=200
    )
    if planes:
        keep = np.abs(points @ planes[0][:3] + planes[0][3]) >= distance_m
    return keep


def facing_camera(cam_from_obj: np.ndarray, points_obj: np.ndarray, normals_obj: np.ndarray) -> np.ndarray:
    """(N,) bool: the samples whose normal faces the camera at the pose (a back-face cull, no occlusion test).

    Args:
        cam_from_obj: (4, 4); points_obj, normals_obj: (N, 3) object frame.
    """
    points_cam = points_obj @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    normals_cam = normals_obj @ cam_from_obj[:3, :3].T
    return np.einsum("ni,ni->n", normals_cam, points_cam) < 0


def model_samples(model: ObjectModel, n_samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) object-frame area-uniform surface samples and (n, 3) their triangles' unit normals.

    :func:`~posekit.datasets.models.sample_points` seeded by ``seed`` alone (so that one mesh
    always gives one cloud), with the face normal of each sample's triangle rather than the
    interpolated vertex normal that rounds sharp edges.

    Raises:
        InputError: the mesh has no faces or no area.
    """
    flat = dataclasses.replace(model, vertex_normals=None) if model.vertex_normals is not None else model
    return sample_points(flat, int(n_samples), np.random.default_rng([int(seed), 0x99F]))


def model_cloud(
    model: ObjectModel, n_samples: int, voxel_m: float, seed: int, *, pca_neighbours: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`model_samples` averaged on a ``voxel_m`` grid.

    Without ``pca_neighbours`` the faces are kept apart (:func:`voxel_average` with normals) and each
    point keeps its faces' mean normal. With it, the cloud is built as :func:`scene_cloud` builds the
    scene's (one point per voxel, PCA normals of that many neighbours), so that descriptors of the
    two clouds agree near edges; each normal is turned to the side of the voxel's face normals.

    Returns:
        points: (V, 3) object frame, metres; normals: (V, 3) unit.
    """
    points, normals = model_samples(model, n_samples, seed)
    if pca_neighbours is None:
        mean, mean_normals = voxel_average(points, voxel_m, normals)
        assert mean_normals is not None
        return mean, mean_normals
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    mean = np.stack([np.bincount(inverse, points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    outward = np.stack([np.bincount(inverse, normals[:, i]) for i in range(3)], axis=1)
    if len(mean) < MIN_CLOUD_POINTS:
        return points, normals
    pca = estimate_normals(mean, k=int(min(max(pca_neighbours, 3), len(mean))), viewpoint=mean.mean(axis=0))
    flip = np.einsum("ni,ni->n", pca, outward) < 0
    pca[flip] *= -1.0
    return mean, pca
