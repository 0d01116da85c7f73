"""Measurement tools: rclpy round trip, graph speed."""
