std_msgs/Header header
zed_msgs/Object[] objects
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: zed_msgs/Object
string label
int16 label_id
string sublabel
float32 confidence
float32[3] position
float32[6] position_covariance
float32[3] velocity
bool tracking_available
int8 tracking_state
int8 action_state
zed_msgs/BoundingBox2Di bounding_box_2d
zed_msgs/BoundingBox3D bounding_box_3d
float32[3] dimensions_3d
bool skeleton_available
int8 body_format
zed_msgs/BoundingBox2Df head_bounding_box_2d
zed_msgs/BoundingBox3D head_bounding_box_3d
float32[3] head_position
zed_msgs/Skeleton2D skeleton_2d
zed_msgs/Skeleton3D skeleton_3d
================================================================================
MSG: zed_msgs/BoundingBox2Di
zed_msgs/Keypoint2Di[4] corners
================================================================================
MSG: zed_msgs/Keypoint2Di
uint32[2] kp
================================================================================
MSG: zed_msgs/BoundingBox3D
zed_msgs/Keypoint3D[8] corners
================================================================================
MSG: zed_msgs/Keypoint3D
float32[3] kp
================================================================================
MSG: zed_msgs/BoundingBox2Df
zed_msgs/Keypoint2Df[4] corners
================================================================================
MSG: zed_msgs/Keypoint2Df
float32[2] kp
================================================================================
MSG: zed_msgs/Skeleton2D
zed_msgs/Keypoint2Df[70] keypoints
================================================================================
MSG: zed_msgs/Skeleton3D
zed_msgs/Keypoint3D[70] keypoints
