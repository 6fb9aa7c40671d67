name: baseline_linemod_gt
paper: "004"
description: >
  baseline_linemod on ground-truth boxes (the oracle detector): LINEMOD (OpenCV's cv2.linemod,
  colour gradients and depth normals, templates over the whole view sphere every 15 degrees with
  15-degree in-plane steps at 1.5 m and 1.9 m) searched inside each box, the most similar
  template's pose turned onto its viewing ray at the measured depth, then Open3D point-to-plane
  ICP on the box's points above their support plane.
nodes:
  detect:
    uses: detectors.ground_truth
  init:
    uses: estimators.linemod
    inputs: [detect]
    params: {elevation_deg: [-90.0, 90.0], distances_m: [1.5, 1.9]}
  refine:
    uses: refiners.open3d_icp
    inputs: [init]
    params: {support_gap_m: 0.008, max_correspondence_m: 0.02}
