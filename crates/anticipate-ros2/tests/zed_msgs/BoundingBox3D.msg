zed_msgs/Keypoint3D[8] corners
