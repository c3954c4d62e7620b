"""rclpy nodes: thin adapters over :mod:`space_stable_ins.core` (one node per module)."""
