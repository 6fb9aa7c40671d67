name: paper004_pape_icp_gt
paper: "004"
description: >
  PAPE's pose inside each ground-truth box, then point-to-plane ICP (Open3D).
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.pape, inputs: [detect]}
  refine: {uses: refiners.open3d_icp, inputs: [init], params: {support_gap_m: 0.008, max_correspondence_m: 0.02}}
