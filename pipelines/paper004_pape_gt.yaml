name: paper004_pape_gt
paper: "004"
description: >
  PAPE's pose with oracle boxes: the view search of paper 004's PAPE run inside each ground-truth
  box (tau_c = 0.6 for pose, section IV-B).
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.pape, inputs: [detect]}
