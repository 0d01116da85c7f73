"""The ``rrsa`` command line: a lazy command registry (``rrsa --help`` imports neither numpy nor rclpy)."""
