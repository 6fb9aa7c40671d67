name: paper001_ssd_rotcnn_icp_gt
paper: "001"
description: >
  Paper 001 (SSD + RotationCNN + ICP) with the oracle detector (GT boxes and masks): the
  RotationCNN (§IV-A; posekit's model, models/tools-table/rotation) regresses the rotation from
  the box crop, the box centre and depth give the position, point-to-point ICP with the
  closed-form SVD step refines it (§IV-B; each scene point paired with the model, the box's support
  plane dropped; see docs/methods/001.md), and the grasp is the model's annotated grasp point
  with the most vertical approach, pre-grasp 10 cm out along its normal (§VII).
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.rotation_cnn, inputs: [detect], params: {model_path: models/tools-table/rotation}}
  refine:
    uses: refiners.point_to_point_icp
    inputs: [init]
    params: {pairing: scene_to_model, support_gap_m: 0.004}
  grasp:  {uses: graspers.model_points, inputs: [refine]}
