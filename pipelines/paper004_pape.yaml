name: paper004_pape
paper: "004"
description: >
  Paper 004's PAPE: textureless parts detected and posed by the probabilistic appearance model
  (edge orientations, depth and hue matched against training views rendered over azimuth 0-360 deg
  and elevation 0-90 deg, coarse-to-fine search, confidence rate with tau_c = 0.5), the pose read
  from the winning view, in-plane rotation, scale and the depth.
nodes:
  detect: {uses: detectors.pape}
  init:   {uses: estimators.pape, inputs: [detect]}
