name: paper003_grid_transformer_gt
paper: "003"
description: >
  Paper 003 (model-free tableware pose) with the oracle detector's GT masks: the mask's
  depth-normal grid and rim points (§3.2-3.3), the transformer encoder regressing rotation,
  translation, size and category (§3.4; posekit's small model, models/tableware/grid-transformer),
  and a rim pinch (an edge pinch for plates) down the rim normal. No mesh is used to estimate the pose.
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.grid_transformer, inputs: [detect], params: {model_path: models/tableware/grid-transformer}}
  grasp:  {uses: graspers.rim, inputs: [init]}
