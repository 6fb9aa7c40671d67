name: baseline_linemod
paper: "004"
description: >
  Paper 004's classical peer baseline: LINEMOD (Hinterstoisser et al.; OpenCV's cv2.linemod with
  colour-gradient and depth-normal modalities) on templates rendered from each mesh over the
  whole view sphere (chair parts rest on any face; the paper's training views are azimuth
  [0, 2pi] x elevation [0, pi/2], §IV-A) every 15 degrees with 15-degree in-plane steps, at 1.5 m
  and 1.9 m (the chair-parts camera range). Each match above 80 % similarity whose depth
  samples agree with the scene gets the template's pose turned onto its viewing ray at the
  measured depth (at most 2 per object after NMS); the estimator passes that pose on, and
  Open3D point-to-plane ICP refines it on the box's points above their support plane
  (benchmarks/exp_paper004_linemod.py).
nodes:
  detect:
    uses: detectors.linemod
    params: {elevation_deg: [-90.0, 90.0], distances_m: [1.5, 1.9], max_per_object: 2}
  init:
    uses: estimators.linemod
    inputs: [detect]
    params: {elevation_deg: [-90.0, 90.0], distances_m: [1.5, 1.9]}
  refine:
    uses: refiners.open3d_icp
    inputs: [init]
    params: {support_gap_m: 0.008, max_correspondence_m: 0.02}
