"""Registration library shared by the ICP refiners (paper 000 §II-B and its peers).

- :mod:`.pyramid`: scene windows and pyramids (depth, points, normals, silhouettes);
- :mod:`.association`: projective data association of model samples with a pyramid level;
- :mod:`.steps`: point-to-plane Gauss-Newton and point-to-point (Kabsch) steps, trust region;
- :mod:`.visibility`: self-occlusion tests of model samples;
- :mod:`.scoring`: e(T) of paper 000 eq. (3), the inlier ratio and pose diagnostics;
- :mod:`.coverage`: the share of the object's scene pixels a posed model explains (the other side);
- :mod:`.samples`: cached model surface samples;
- :mod:`.regions`: scene regions of point-cloud ICPs and hypothesis grouping;
- :mod:`.projective`: the batched pyramidal projective ICP kernel and its parameters.

Method notes: ``docs/methods/000.md``.
"""

from __future__ import annotations

from posekit.registration.association import Association, LevelSamples, associate, pixel_indices
from posekit.registration.closest import ClosestSampleGrid, nearest_facing
from posekit.registration.coverage import explained_fraction, level_mask
from posekit.registration.projective import (
    ProjectiveIcpSettings,
    ProjectiveRefiner,
    level_point_count,
    projective_icp_batch,
    score_poses,
    window_scene,
)
from posekit.registration.pyramid import (
    ScenePyramid,
    build_scene_pyramid,
    crop_intrinsics,
    fast_normals,
    hypothesis_window,
    point_map,
    window_radius,
)
from posekit.registration.regions import (
    Region,
    RegionSettings,
    centroid_translation,
    detection_mask,
    group_by_region,
    group_hypotheses,
    region_mask,
    scene_region_points,
    support_around_box,
)
from posekit.registration.samples import ModelSampleCache
from posekit.registration.scoring import (
    MIN_INLIERS,
    IcpBatchResult,
    diagnostics_from,
    fit_metrics,
    unchanged_hypothesis,
    with_iterations,
)
from posekit.registration.steps import (
    JacobianBuffers,
    apply_increment,
    cap_step,
    kabsch_batch,
    point_to_plane_system,
    point_to_point_terms,
    rodrigues,
    solve_damped,
)
from posekit.registration.visibility import render_visibility, self_occlusion_visibility, zbuffer_visibility

__all__ = [
    "MIN_INLIERS",
    "Association",
    "ClosestSampleGrid",
    "IcpBatchResult",
    "JacobianBuffers",
    "LevelSamples",
    "ModelSampleCache",
    "ProjectiveIcpSettings",
    "ProjectiveRefiner",
    "Region",
    "RegionSettings",
    "ScenePyramid",
    "apply_increment",
    "associate",
    "build_scene_pyramid",
    "cap_step",
    "centroid_translation",
    "crop_intrinsics",
    "detection_mask",
    "diagnostics_from",
    "explained_fraction",
    "fast_normals",
    "fit_metrics",
    "group_by_region",
    "group_hypotheses",
    "hypothesis_window",
    "kabsch_batch",
    "level_mask",
    "level_point_count",
    "nearest_facing",
    "pixel_indices",
    "point_map",
    "point_to_plane_system",
    "point_to_point_terms",
    "projective_icp_batch",
    "region_mask",
    "render_visibility",
    "rodrigues",
    "scene_region_points",
    "score_poses",
    "self_occlusion_visibility",
    "solve_damped",
    "support_around_box",
    "unchanged_hypothesis",
    "window_radius",
    "window_scene",
    "with_iterations",
    "zbuffer_visibility",
]
