"""rosbag2 (MCAP) bags for hexapole: pure writer/reader cores, recorder and player nodes."""
