"""ROS 2 on the wire and on disk: dynobs messages as ROS 2 types (SI units, REP 103 frames),
CDR through the ``rosbags`` type store, and the bridge over rmw_zenoh's key expressions."""
