name: paper000_yolo_fibonacci_icp
paper: "000"
description: >
  Paper 000 (Foussereau et al.), the paper's own system end to end: the YOLO detector trained on
  cut-and-paste data (§ III-A; posekit's nano model, models/retail-fallen/detector), box-centre
  initialisation (eq. 2), Fibonacci multi-start (eq. 4-5, N = 24, run when e > 1e-6) around the
  multi-scale projective point-to-plane ICP, principal-axis grasp.
  The starts sit behind the detection mask's 3-D centroid when the detector gives masks
  (posekit's start_position: mask_centroid), else at the box-centre position; the start set is
  turned so that one start lays an elongated model's long axis along the mask's 3-D principal axis
  (posekit's lattice: mask_axis). Then the pose or one of its geometric twins is chosen by the
  model's print against the image (posekit's twin verification).
  The multi-start's choice is two-sided: a candidate must also explain at least 0.97 x the best one's share of
  the object's mask pixels (posekit's relative_explained; a flipped tool leaves its real head unexplained).
nodes:
  detect: {uses: detectors.yolo_onnx, params: {model_path: models/retail-fallen/detector}}
  init:   {uses: estimators.bbox_center, inputs: [detect]}
  refine: {uses: refiners.multistart_icp, inputs: [init], params: {base: refiners.projective_icp, starts: fibonacci, n: 24,
                  start_position: mask_centroid, centroid_push: 0.25,
                  lattice: mask_axis, relative_explained: 0.97}}
  verify: {uses: refiners.twin_verification, inputs: [refine]}
  grasp:  {uses: graspers.principal_axis, inputs: [verify], params: {max_width_m: 0.12}}
