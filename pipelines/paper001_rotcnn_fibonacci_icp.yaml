name: paper001_rotcnn_fibonacci_icp
paper: "001"
description: >
  Cross-paper: paper 001's RotationCNN rotation (models/tools-table/rotation) as the seed of paper
  000's Fibonacci multi-start (eq. 4-5, N = 24) around the multi-scale projective ICP, with the
  SSD detector (models/tools-table/ssd, on the image and its mirror) and paper 001's model-point grasp.
nodes:
  detect: {uses: detectors.ssd_onnx, params: {model_path: models/tools-table/ssd, flip_test: true}}
  init:   {uses: estimators.rotation_cnn, inputs: [detect], params: {model_path: models/tools-table/rotation}}
  refine: {uses: refiners.multistart_icp, inputs: [init], params: {base: refiners.projective_icp, starts: fibonacci, n: 24}}
  grasp:  {uses: graspers.model_points, inputs: [refine]}
