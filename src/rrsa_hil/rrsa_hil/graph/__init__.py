"""Running the node graph: the launcher behind scripts/run_graph.sh, ROS domains, the Fast DDS profile."""
