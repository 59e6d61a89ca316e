zed_msgs/Keypoint3D[70] keypoints
