zed_msgs/Keypoint2Di[4] corners
