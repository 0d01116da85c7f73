"""rosbag2 bags: writing, reading (signals), repair, the fast MCAP path. Nothing here draws or runs a graph."""
