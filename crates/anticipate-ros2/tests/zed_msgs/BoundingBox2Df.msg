zed_msgs/Keypoint2Df[4] corners
