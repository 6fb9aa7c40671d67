name: paper001_ssd_rotcnn_icp
paper: "001"
description: >
  Paper 001 (SSD + RotationCNN + ICP) end to end: the SSD detector (§IV-C; posekit's nano SSD,
  models/tools-table/ssd, run on the image and its mirror), the RotationCNN (§IV-A; models/tools-table/rotation) regressing the
  rotation from the box crop, the box centre and depth for the position, point-to-point ICP with
  the closed-form SVD step (§IV-B; each scene point paired with the model, the box's support
  plane dropped; see docs/methods/001.md), and the model's annotated grasp point with the most
  vertical approach, pre-grasp 10 cm out along its normal (§VII).
nodes:
  detect: {uses: detectors.ssd_onnx, params: {model_path: models/tools-table/ssd, flip_test: true}}
  init:   {uses: estimators.rotation_cnn, inputs: [detect], params: {model_path: models/tools-table/rotation}}
  refine:
    uses: refiners.point_to_point_icp
    inputs: [init]
    params: {pairing: scene_to_model, support_gap_m: 0.004}
  grasp:  {uses: graspers.model_points, inputs: [refine]}
