name: paper002_yolo_pnp_iterative_ransac
paper: "002"
description: >
  Paper 002's hybrid system (§ 5): YOLOv8-pose keypoints of the brake plate (four corners and
  the reference point, § 5.1; posekit's keypoint model, models/brake-plates/keypoints, with its
  second pass on full-resolution crops, models/brake-plates/keypoints-crop),
  fitted to the image edges of the plate's outline (posekit's addition: `edge_refine`), then the iterative Levenberg-Marquardt solver (§ 5.3.3) inside RANSAC (§ 5.3.5; the solver re-run on the inliers).
  Grasp: a suction cup at the plate's centre of gravity on its top face.
nodes:
  detect: {uses: detectors.onnx_keypoints, params: {model_path: models/brake-plates/keypoints,
                                               refine_model_path: models/brake-plates/keypoints-crop,
                                               edge_refine: true}}
  pose:   {uses: estimators.pnp, inputs: [detect], params: {solver: iterative, ransac: true}}
  grasp:  {uses: graspers.suction_cog, inputs: [pose]}
