"""Hexapole common: what every package shares (ROS conventions, node runner, diagnostics, parameter files, lock-step
holds, image formats and messages, the sensor geometry and its ROI follower). It imports no other package of this project."""
