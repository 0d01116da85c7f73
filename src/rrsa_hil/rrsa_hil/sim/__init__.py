"""The in-process engine and the linear/spectral analyses of the loop (numpy/scipy, no ROS)."""
