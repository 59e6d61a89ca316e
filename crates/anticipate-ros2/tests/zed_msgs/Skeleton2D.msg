zed_msgs/Keypoint2Df[70] keypoints
