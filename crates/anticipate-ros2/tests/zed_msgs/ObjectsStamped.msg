std_msgs/Header header
zed_msgs/Object[] objects
