# The valve as perceived (paper Sec. II-C / III-A "valve data"), expressed in the torso frame Sigma_t.
# Published by perception_node on /coman/valve/data; consumed by manipulation_node and walking_node.

std_msgs/Header header          # frame_id "torso"; stamp = capture time of the RGB-D frame pair [sim time]
geometry_msgs/Pose center       # position: centre of the rim circle [m] in header.frame_id.
                                # orientation: its z axis is the valve's rotation axis, pointing out of the
                                # valve face toward the robot; x, y complete a right-handed frame (x horizontal
                                # where possible). Positive valve rotation is right-handed about this z.
float64 radius                  # rim radius (centre of the rim tube) [m]
float64 confidence              # [0..1]; 0 = nothing seen. Consumers act only on confirmed estimates.
bool confirmed                  # true once enough consistent detections agree (perception parameter)
uint32 inlier_count             # rim points supporting the circle fit [-]
float64 fit_residual            # RMS distance of the inliers to the fitted 3D circle [m]
float64[] spoke_angles          # directions of the wheel's spokes [rad] about the z axis of center.orientation,
                                # from its x axis (empty: not seen). The hands grasp the rim clear of them.
uint32 detections               # consecutive consistent detections behind this estimate [-]. confirmed with
                                # detections 0: not a fresh detection but an earlier confirmed estimate carried
                                # over by walking_node's leg odometry (close up the valve is below the camera)
