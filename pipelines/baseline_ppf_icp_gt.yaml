name: baseline_ppf_icp_gt
paper: "004"
description: >
  Paper-004 peer baseline: OpenCV point pair features (Drost et al. 2010; relative sampling step 0.05,
  30 angle bins, 1/5 of the scene points as references) on the voxel cloud of each detection, OpenCV ICP
  (5 iterations, paper 004 §IV) on the 10 best pose clusters, the best by inlier ratio;
  oracle detector (GT boxes and masks).
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.ppf, inputs: [detect]}
  grasp:  {uses: graspers.principal_axis, inputs: [init], params: {max_width_m: 0.12}}
