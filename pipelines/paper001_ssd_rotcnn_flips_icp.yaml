name: paper001_ssd_rotcnn_flips_icp
paper: "001"
description: >
  Paper 001's RotationCNN + point-to-point ICP (models/tools-table/rotation; scene-to-model pairs), with posekit's
  addition for the rotations a CNN confuses on flat and long tools: when the ICP's fit from the
  CNN's rotation is poor, it runs again from that rotation turned 180° about each model axis and
  keeps the best fit (refiners.multistart_icp, starts: flips). SSD detector (models/tools-table/ssd,
  on the image and its mirror), model-point grasp (§VII).
nodes:
  detect: {uses: detectors.ssd_onnx, params: {model_path: models/tools-table/ssd, flip_test: true}}
  init:   {uses: estimators.rotation_cnn, inputs: [detect], params: {model_path: models/tools-table/rotation}}
  refine:
    uses: refiners.multistart_icp
    inputs: [init]
    params:
      base: refiners.point_to_point_icp
      base_params: {pairing: scene_to_model, support_gap_m: 0.004}
      starts: flips
  grasp:  {uses: graspers.model_points, inputs: [refine]}
