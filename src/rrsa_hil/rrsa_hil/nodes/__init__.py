"""ROS nodes of this package: the recorder, the bag player and the live view (Foxglove WebSocket)."""
