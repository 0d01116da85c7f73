"""Interface contract of the RRSA HIL graph: topics, message types, QoS and conversions (standard messages only)."""
