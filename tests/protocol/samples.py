"""One representative instance of every message type, shared by the protocol tests."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

import protocol as p

HEADER: dict[str, Any] = {"robot": "r1", "seq": 7, "stamp": 0.7}


def every_message() -> list[p.Message]:
    seg = p.Feature(
        center=(1.0, 2.0),
        endpoints=((0.0, 1.0), (2.0, 3.0)),
        slope=1.0,
        intercept=1.0,
        beams=(10, 11, 12),
    )
    vertical = p.Feature(
        center=(5.0, 2.0), endpoints=((5.0, 0.0), (5.0, 4.0)), slope=math.inf, intercept=5.0
    )
    return [
        p.Scan(
            **HEADER,
            ranges=np.array([1.5, math.inf, 99.0]),
            bearings_rad=np.array([-0.26, 0.0, 0.26]),
            cone_rad=math.radians(10),
            max_range=100.0,
            sensor_radius=5.0,
        ),
        p.Odometry(**HEADER, d_forward=3.2, d_theta_rad=-0.01),
        p.Pose(**HEADER, x=200.0, y=40.0, theta_rad=1.57, speed=3.2, omega_rad=0.0),
        p.PointWindow(
            **HEADER, points=np.array([[1.0, 2.0, 6.0, 11.0], [3.0, 4.0, 7.0, 12.0]]), window=5
        ),
        p.PointWindow(**HEADER, points=np.zeros((0, 4)), window=5),
        p.Features(**HEADER, objects=(seg, vertical)),
        p.ObjectReport(
            **HEADER,
            method="sta",
            objects=(
                p.ReportedObject(center=(1.0, 2.0), label="dynamic", confidence=0.9),
                p.ReportedObject(
                    center=(3.0, 4.0),
                    label="static",
                    confidence=0.6,
                    endpoints=((2.0, 4.0), (4.0, 4.0)),
                    beams=(3, 4),
                    track=12,
                    velocity=(0.5, -0.25),
                ),
            ),
            compute_ms=0.12,
        ),
        p.Tracks(
            **HEADER,
            methods=("cba1", "sta"),
            tracks=(
                p.Track(
                    id=3,
                    label="dynamic",
                    confidence=0.75,
                    votes={"sta": "dynamic", "cba1": "static"},
                    position=(10.0, 20.0),
                    velocity=(3.0, 0.0),
                    covariance=(
                        (1.0, 0.0, 0.0, 0.0),
                        (0.0, 1.0, 0.0, 0.0),
                        (0.0, 0.0, 0.5, 0.0),
                        (0.0, 0.0, 0.0, 0.5),
                    ),
                    state="confirmed",
                ),
            ),
        ),
        p.VelocityCommand(**HEADER, speed=2.5, omega_rad=0.1, reason="avoid track 3"),
        p.GroundTruth(
            **HEADER,
            objects=(
                p.TruthObject(
                    id="box-1",
                    dynamic=False,
                    velocity=(0.0, 0.0),
                    polygon=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)),
                ),
                p.TruthObject(
                    id="walker-1", dynamic=True, velocity=(3.0, 0.0), circle=(5.0, 5.0, 2.0)
                ),
            ),
            beam_owner=("box-1", None, "walker-1"),
            robot_pose=(200.0, 40.0, 1.57),
            robot_velocity=(3.2, 0.05),
        ),
    ]
