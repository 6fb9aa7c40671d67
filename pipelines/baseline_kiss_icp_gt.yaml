name: baseline_kiss_icp_gt
description: >
  Peer baseline: KISS-ICP (point-to-point, robust kernel, voxel hash map) inside the same
  Fibonacci multi-start (N = 24) and initialisation as paper 000; oracle detector (GT boxes and masks).
  The starts sit behind the detection mask's 3-D centroid (posekit's start_position: mask_centroid;
  the box-centre position is 5-15 cm off for tools and boxes, beyond the ICP's basin), and the start set
  is turned so that one start lays an elongated model's long axis along the mask's 3-D principal axis
  (posekit's lattice: mask_axis; the lattice's spread is the paper's).
  The multi-start's choice is two-sided: a candidate must also explain at least 0.97 x the best one's share of
  the object's mask pixels (posekit's relative_explained; a flipped tool leaves its real head unexplained).
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.bbox_center, inputs: [detect]}
  refine: {uses: refiners.multistart_icp, inputs: [init], params: {base: refiners.kiss_icp, starts: fibonacci, n: 24,
                  start_position: mask_centroid, centroid_push: 0.25,
                  lattice: mask_axis, relative_explained: 0.97}}
  grasp:  {uses: graspers.principal_axis, inputs: [refine], params: {max_width_m: 0.12}}
