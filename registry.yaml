# The catalogue of posekit's built-in methods: the single source of truth for built-ins.
# Each entry: name (STAGE.name), stage, entry (module:Class), paper (papers/INDEX.md id or
# null), requires (what the method needs), summary (one line).
methods:
  - name: detectors.ground_truth
    stage: detector
    entry: posekit.plugins.detectors.ground_truth:GroundTruthDetector
    paper: null
    requires: [gt]
    summary: Oracle detector from the ground-truth boxes and masks, with optional noise (BOP default detections).

  - name: selectors.best_score
    stage: selector
    entry: posekit.plugins.selectors.best_score:BestScoreSelector
    paper: null
    requires: []
    summary: Fan-in that merges several upstream lists and keeps the top-k by score per object.

  - name: refiners.projective_icp
    stage: refiner
    entry: posekit.plugins.refiners.projective_icp:ProjectiveICP
    paper: "000"
    requires: [depth, mesh]
    summary: Multi-scale pyramidal projective point-to-plane ICP (3 levels, δd 5 cm, δθ 45°, Cholesky), batched over hypotheses.

  - name: refiners.point_to_point_icp
    stage: refiner
    entry: posekit.plugins.refiners.point_to_point_icp:PointToPointICP
    paper: null
    requires: [depth, mesh]
    summary: Besl–McKay point-to-point ICP with the closed-form SVD step and cKDTree neighbours on the detection region.

  - name: refiners.twin_verification
    stage: refiner
    entry: posekit.plugins.refiners.twin_verification:TwinVerification
    paper: null
    requires: [depth, mesh]
    summary: After any refiner, picks the pose or one of its geometric twins (a box turned 180°, a can about its axis) by the rendered print against the image; flags ambiguous poses.

  - name: refiners.multistart_icp
    stage: refiner
    entry: posekit.plugins.refiners.multistart_icp:MultiStartICP
    paper: "000"
    requires: [depth, mesh]
    summary: Fibonacci (eq. 4–5) or random multi-start around any ICP refiner when e > Δe, with an inlier guard and coarse-to-fine pruning.

  - name: refiners.open3d_icp
    stage: refiner
    entry: posekit.plugins.refiners.open3d_icp:Open3dICP
    paper: null
    requires: [depth, mesh]
    summary: Open3D registration_icp point-to-plane (or colored ICP) between the scene region and sampled model points.

  - name: refiners.kiss_icp
    stage: refiner
    entry: posekit.plugins.refiners.kiss_icp_refiner:KissICP
    paper: null
    requires: [depth, mesh]
    summary: KISS-ICP point-to-point registration with a robust kernel of the scene region to a voxel hash map of the model.

  - name: estimators.bbox_center
    stage: estimator
    entry: posekit.plugins.estimators.bbox_center:BBoxCenterEstimator
    paper: "000"
    requires: [depth, mesh]
    summary: Box centre pixel + depth (eq. 2), shifted to the centroid; standing/fallen orientation from the box h/w.

  - name: graspers.principal_axis
    stage: grasper
    entry: posekit.plugins.graspers.principal_axis:PrincipalAxisGrasper
    paper: "000"
    requires: [mesh]
    summary: Most-vertical 2-finger approach orthogonal to the PCA principal axis within the gripper opening, plus tilted candidates.

  - name: detectors.depth_clusters
    stage: detector
    entry: posekit.plugins.detectors.depth_clusters:DepthClusterDetector
    paper: "000"
    requires: [depth, mesh]
    summary: Training-free detector - support planes (and curved cloth) removed, depth-edge- and crease-aware clusters split by colour when touching, classes by rendered views (size and colour).

  - name: detectors.depth_segments
    stage: detector
    entry: posekit.plugins.detectors.depth_segments:DepthSegmentDetector
    paper: "003"
    requires: [depth]
    summary: Class-agnostic, training-free masks - RANSAC support planes removed, regions cut at depth jumps and concave creases; holes without depth on a support proposed too.

  - name: estimators.grid_transformer
    stage: estimator
    entry: posekit.plugins.estimators.grid_transformer:GridTransformerEstimator
    paper: "003"
    requires: [depth, mask]
    summary: Model-free pose - a depth-normal grid and rim points from the mask, a transformer regressing rotation, translation, size and category (ONNX Runtime); a mask without depth is posed upright from its silhouette on the support.

  - name: detectors.sam_onnx
    stage: detector
    entry: posekit.plugins.detectors.sam_onnx:SamOnnxDetector
    paper: "003"
    requires: [rgb]
    summary: Prompted by upstream boxes - masks from a user's Segment Anything export (image encoder + prompt decoder ONNX pair), one decoder run per box.

  - name: detectors.openvocab_onnx
    stage: detector
    entry: posekit.plugins.detectors.openvocab_onnx:OpenVocabOnnxDetector
    paper: "003"
    requires: [rgb]
    summary: Boxes named by text from a user's open-vocabulary detector export (OWL-ViT / YOLO-World image graph), the prompts' embeddings precomputed in a side file.

  - name: estimators.pnp
    stage: estimator
    entry: posekit.plugins.estimators.pnp:PnPEstimator
    paper: "002"
    requires: [keypoints]
    summary: OpenCV PnP from detection keypoints (EPnP, IPPE, iterative LM, AP3P, SQPnP), optionally in RANSAC, after undistorting them.

  - name: detectors.contour_keypoints
    stage: detector
    entry: posekit.plugins.detectors.contour_keypoints:ContourKeypointDetector
    paper: "002"
    requires: [depth, mesh, keypoints]
    summary: Training-free keypoints of a flat part - top face above the support plane, corners ordered by a rigid outline fit, sub-pixel outline refinement.

  - name: detectors.onnx_keypoints
    stage: detector
    entry: posekit.plugins.detectors.onnx_keypoints:OnnxKeypointDetector
    paper: "002"
    requires: [rgb]
    summary: YOLOv8-pose model exported to ONNX (Ultralytics layout) through onnxruntime - letterbox, decode, NMS, boxes and keypoints; optional second pass on full-resolution crops.

  - name: detectors.template_match
    stage: detector
    entry: posekit.plugins.detectors.template_match:TemplateMatchDetector
    paper: "002"
    requires: [depth, mesh]
    summary: NI Vision chain in OpenCV - 16-bit depth threshold, particle filter, equalisation, coarse-to-fine rotated template match (r_z, centre).

  - name: estimators.analytic_inclination
    stage: estimator
    entry: posekit.plugins.estimators.analytic_inclination:AnalyticInclinationEstimator
    paper: "002"
    requires: [depth, mesh]
    summary: Angle-of-inclination pose of a planar part - p_z from depth, r_x, r_y from robust line fits along its axes, r_z from the match.

  - name: graspers.suction_cog
    stage: grasper
    entry: posekit.plugins.graspers.suction_cog:SuctionCoGGrasper
    paper: "002"
    requires: [mesh]
    summary: Suction or magnetic cup on the top face above the volume centroid, approaching along the face normal with a pre-grasp offset.

  - name: graspers.model_points
    stage: grasper
    entry: posekit.plugins.graspers.model_points:ModelPointsGrasper
    paper: "001"
    requires: [mesh]
    summary: Grasp points and normals annotated on the model, moved by the pose; pre-grasp 10 cm out along the normal, most vertical reachable first.

  - name: graspers.rim
    stage: grasper
    entry: posekit.plugins.graspers.rim:RimGrasper
    paper: "003"
    requires: []
    summary: A pinch across the rim wall of bowls and cups (an edge pinch for plates), down the rim normal, from the pose and the model's or estimated size.

  - name: detectors.yolo_onnx
    stage: detector
    entry: posekit.plugins.detectors.yolo_onnx:YoloOnnxDetector
    paper: "000"
    requires: [rgb]
    summary: YOLOv8-layout ONNX detector (posekit train or an Ultralytics export) through onnxruntime - letterbox, decode, class-aware NMS, class map from model.json.

  - name: detectors.ssd_onnx
    stage: detector
    entry: posekit.plugins.detectors.ssd_onnx:SsdOnnxDetector
    paper: "001"
    requires: [rgb]
    summary: SSD-layout ONNX detector (posekit train --arch ssd, or boxes + scores exports, decoded or with priors) through onnxruntime - resize, decode, class-wise NMS.

  - name: estimators.rotation_cnn
    stage: estimator
    entry: posekit.plugins.estimators.rotation_cnn:RotationCNNEstimator
    paper: "001"
    requires: [rgb, depth, mesh]
    summary: RotationCNN (5 conv + 3 FC) regresses the rotation from the box crop, SVD-projected; position from the box centre and depth.

  - name: estimators.moment_tip
    stage: estimator
    entry: posekit.plugins.estimators.moment_tip:MomentTipEstimator
    paper: "004"
    requires: [rgb, mesh]
    summary: Small-part tip and in-plane axis from image moments (eq. 4-8) - Canny edges in the box, filled region or mask, major-axis end on the tip's side (gravity or a hint), nearest edge point, tip-window refinement; pose at the tip.

  - name: detectors.whole_scene
    stage: detector
    entry: posekit.plugins.detectors.whole_scene:WholeSceneDetector
    paper: null
    requires: []
    summary: One full-image detection per known object (no mask), meaning "search the whole scene" for the global point-cloud estimators.

  - name: estimators.ppf
    stage: estimator
    entry: posekit.plugins.estimators.ppf:PpfEstimator
    paper: "004"
    requires: [depth, mesh]
    summary: Paper-004 peer - OpenCV point pair features (Drost et al.) on the region's voxel cloud with PCA normals, OpenCV ICP (5 iterations) on the best clusters, top-k by inlier ratio.

  - name: estimators.fpfh_ransac
    stage: estimator
    entry: posekit.plugins.estimators.fpfh_ransac:FpfhRansacEstimator
    paper: "004"
    requires: [depth, mesh]
    summary: Paper-004 peer - Open3D FPFH features, RANSAC global registration on feature matches, point-to-plane ICP (5 iterations), scored by the inlier ratio.

  - name: detectors.pape
    stage: detector
    entry: posekit.plugins.detectors.pape:PapeDetector
    paper: "004"
    requires: [rgb, mesh]
    summary: PAPE - edge-orientation, depth and hue features matched to rendered views by Monte-Carlo voting, precision search and the confidence rate; masks and poses.

  - name: estimators.pape
    stage: estimator
    entry: posekit.plugins.estimators.pape:PapeEstimator
    paper: "004"
    requires: [rgb, mesh]
    summary: PAPE's pose - the PAPE detector's hypothesis as is, or PAPE's view search inside any other detection's box.

  - name: detectors.linemod
    stage: detector
    entry: posekit.plugins.detectors.linemod:LinemodDetector
    paper: "004"
    requires: [rgb, depth, mesh]
    summary: LINEMOD peer baseline (OpenCV cv2.linemod, colour gradients + depth normals) on templates rendered over a view sphere; whole-image match, depth check, per-object NMS, a 6-DoF pose per detection.

  - name: estimators.linemod
    stage: estimator
    entry: posekit.plugins.estimators.linemod:LinemodEstimator
    paper: "004"
    requires: [rgb, depth, mesh]
    summary: The LINEMOD detection's own pose, or for any other box (ground truth, a learned detector) the best LINEMOD template matched inside it.
