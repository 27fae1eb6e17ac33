"""Input/output: ROS 2 bags (MCAP/sqlite3) and message <-> numpy conversion."""
