"""ROS recordings as the sensor source (issue #11): read with ``rosbags``, converted to px.

:mod:`.scan` (LaserScan -> ScanData), :mod:`.reader` (the files, :class:`~.reader.BagError`),
:mod:`.motion` (odometry increments, scan matching), :mod:`.source` (a recording ready to
play) are pure; :mod:`.node` is the Zenoh node that takes the simulator's place.
"""
