name: paper004_pape_icp
paper: "004"
description: >
  PAPE followed by ICP, the next step paper 004 suggests for manipulation (section IV-B): PAPE's
  detections and poses, then point-to-plane ICP (Open3D) of the detection's points (PAPE's
  silhouette as the mask, less the points within 8 mm of its support plane) to the model.
nodes:
  detect: {uses: detectors.pape}
  init:   {uses: estimators.pape, inputs: [detect]}
  refine: {uses: refiners.open3d_icp, inputs: [init], params: {support_gap_m: 0.008, max_correspondence_m: 0.02}}
