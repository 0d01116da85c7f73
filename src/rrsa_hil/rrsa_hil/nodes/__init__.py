"""ROS nodes of this package: the recorder and the bag player."""
