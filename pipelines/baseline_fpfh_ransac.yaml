name: baseline_fpfh_ransac
paper: "004"
description: >
  Paper-004 peer baseline: Open3D FPFH features (radius 5 voxels, voxel = diameter / 25), RANSAC
  global registration on the feature matches, point-to-plane ICP (5 iterations, paper 004 §IV),
  the best of 3 seeded runs by inlier ratio;
  whole-scene search (one full-image detection per model, the dominant plane dropped).
nodes:
  detect: {uses: detectors.whole_scene}
  init:   {uses: estimators.fpfh_ransac, inputs: [detect]}
  grasp:  {uses: graspers.principal_axis, inputs: [init], params: {max_width_m: 0.12}}
