"""Avoidance controller: steers to the goal around static edges and predicted dynamic tracks."""
