name: paper003_grid_fibonacci_icp_gt
paper: "003"
description: >
  Paper 003's transformer pose as the seed of paper 000's refinement, with the oracle detector's
  GT masks: the grid transformer (models/tableware/grid-transformer), then the projective ICP,
  restarted from the Fibonacci orientations when its fit error stays high (paper 000 §III-B,
  N = 24), and the rim pinch.
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.grid_transformer, inputs: [detect], params: {model_path: models/tableware/grid-transformer}}
  refine: {uses: refiners.multistart_icp, inputs: [init], params: {base: refiners.projective_icp, starts: fibonacci, n: 24}}
  grasp:  {uses: graspers.rim, inputs: [refine]}
