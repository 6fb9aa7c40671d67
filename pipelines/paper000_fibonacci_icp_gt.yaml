name: paper000_fibonacci_icp_gt
paper: "000"
description: >
  Paper 000 (Foussereau et al.): box-centre initialisation (eq. 2), Fibonacci multi-start
  (eq. 4-5, N = 24, run when e > 1e-6) around the multi-scale projective point-to-plane ICP,
  principal-axis grasp; oracle detector (GT boxes and masks).
  The starts sit behind the detection mask's 3-D centroid (posekit's start_position: mask_centroid;
  the box-centre position is 5-15 cm off for tools and boxes, beyond the ICP's basin), and the start set
  is turned so that one start lays an elongated model's long axis along the mask's 3-D principal axis
  (posekit's lattice: mask_axis; the lattice's spread is the paper's).
  Then the pose or one of its geometric twins (a box turned 180°, a can about its axis) is chosen
  by the model's print against the image (posekit's twin verification; without colours it flags
  the ambiguity).
  The multi-start's choice is two-sided: a candidate must also explain at least 0.97 x the best one's share of
  the object's mask pixels (posekit's relative_explained; a flipped tool leaves its real head unexplained).
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.bbox_center, inputs: [detect]}
  refine: {uses: refiners.multistart_icp, inputs: [init], params: {base: refiners.projective_icp, starts: fibonacci, n: 24,
                  start_position: mask_centroid, centroid_push: 0.25,
                  lattice: mask_axis, relative_explained: 0.97}}
  verify: {uses: refiners.twin_verification, inputs: [refine]}
  grasp:  {uses: graspers.principal_axis, inputs: [verify], params: {max_width_m: 0.12}}
