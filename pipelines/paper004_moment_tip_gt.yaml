name: paper004_moment_tip_gt
paper: "004"
description: >
  Paper 004's tip detection (§3, eq. 4–8) on oracle detections (GT boxes and visible masks) of a
  screw or driver bit held in a gripper: Canny edge points in the box, the region they enclose
  (here the mask), image moments for the centroid, major axis and θ, the axis end on the tip's side
  (the part hangs tip-down from the gripper, so along gravity), the tip as the edge point nearest to
  it, re-estimated on a window behind the tip; the pose puts the model's tip at that pixel with its
  axis along θ, at the depth found there or the grip distance.
nodes:
  detect: {uses: detectors.ground_truth}
  tip:    {uses: estimators.moment_tip, inputs: [detect]}
