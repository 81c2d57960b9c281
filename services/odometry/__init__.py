"""Odometry/map builder service: pure core (:mod:`services.odometry.core`) and Zenoh node."""
