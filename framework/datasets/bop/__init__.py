"""BOP datasets (scenewise layout): a lazy reader, a deterministic writer and the results CSV.

Layout (``{split}`` is for example ``test``, ``val``, ``train_pbr`` or ``test_primesense``)::

    ROOT/models/obj_%06d.ply + models_info.json       (also models_eval/)
    ROOT/{split}/%06d/rgb/%06d.png|.jpg               (or gray/%06d.tif|.png)
    ROOT/{split}/%06d/depth/%06d.png                  uint16, × depth_scale → mm
    ROOT/{split}/%06d/mask_visib/%06d_%06d.png        im_id, gt index
    ROOT/{split}/%06d/scene_camera.json               cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm)
    ROOT/{split}/%06d/scene_gt.json                   cam_R_m2c, cam_t_m2c (mm), obj_id
    ROOT/{split}/%06d/scene_gt_info.json              bbox_visib (x, y, w, h), visib_fract, ...
    ROOT/test_targets_bop19.json                      im_id, inst_count, obj_id, scene_id

BOP's millimetres and depth_scale units are converted to metres here and nowhere else.
"""

from __future__ import annotations

from posekit.datasets.bop.layout import TARGETS_FILE, depth_from_uint16, depth_to_uint16
from posekit.datasets.bop.reader import BopDataset
from posekit.datasets.bop.results import RESULTS_HEADER, read_results_csv, results_csv_name, write_results_csv
from posekit.datasets.bop.writer import BopWriter, write_extrinsics

__all__ = [
    "RESULTS_HEADER",
    "TARGETS_FILE",
    "BopDataset",
    "BopWriter",
    "depth_from_uint16",
    "depth_to_uint16",
    "read_results_csv",
    "results_csv_name",
    "write_extrinsics",
    "write_results_csv",
]
