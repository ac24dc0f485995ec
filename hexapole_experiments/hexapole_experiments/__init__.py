"""Hexapole experiments: offline analysis of recorded runs (no rclpy in the analysis modules)."""
