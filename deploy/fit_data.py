"""What the fits of ``dynobs fit`` read: every sample of some dev scenes, as fusion saw it.

Shared by ``dynobs fit fusion`` (:mod:`deploy.fit`) and ``dynobs fit fusion-settings``
(:mod:`deploy.fit_fusion_settings`). Every scene runs in process
(:func:`deploy.inprocess.run_scenario`) open loop, with every default classifier and a fusion
whose inputs are recorded: the methods' reports do not depend on fusion then.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

FIT_METHODS = ("sta", "mba", "cba1", "cba2", "kf")
"""The methods the table is fitted for (the shipped ones; a plugin gets ``default_evidence``)."""


def _recording_fusion() -> Any:
    """A real Fusion that also keeps what it was fed each sample: (reports, omega_rad, scan,
    pose)."""
    from services.fusion.core import Fusion
    from services.fusion.fit import fit_config

    class RecordingFusion(Fusion):
        def __init__(self) -> None:
            # What it records are its inputs, which open loop do not depend on its labels: so
            # a constant track model, and the fit never reads the model it replaces.
            super().__init__(fit_config())
            self.fed: list[tuple[dict[str, tuple[Any, ...]], float, Any, Any]] = []
            """Per sample: (reports, omega_rad, scan, pose)."""

        def update(self, reports: Mapping[str, Sequence[Any]], omega_rad: float = 0.0,
                   **kwargs: Any) -> Any:
            self.fed.append(({m: tuple(d) for m, d in reports.items()}, omega_rad,
                             kwargs.get("scan"), kwargs.get("pose")))
            return super().update(reports, omega_rad, **kwargs)

    return RecordingFusion()


def _collect_one(scenario: Any, methods: Sequence[str]) -> list[Any]:
    """Every sample of one scenario as :class:`services.fusion.fit.FitSample`, open loop."""
    from deploy.inprocess import run_scenario
    from services.classifiers import registry
    from services.fusion.fit import FitSample

    fusion = _recording_fusion()
    result = run_scenario(scenario, [registry.create(m) for m in methods], fusion=fusion)
    return [FitSample(reports=reports, omega_rad=omega, frame=frame, scan=scan, pose=pose)
            for (reports, omega, scan, pose), frame in zip(fusion.fed, result.frames,
                                                           strict=True)]


def collect(scenarios: Sequence[Any], methods: Sequence[str],
            workers: int | None = None) -> list[list[Any]]:
    """Every sample of `scenarios` as :class:`services.fusion.fit.FitSample`, open loop: one
    list per scene, in order. Scenes are independent, so they run in `workers` processes
    (default: one per core, at most 2; spawned, not forked, since the caller may hold Zenoh
    sessions and their threads); the result does not depend on how many."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    from tqdm import tqdm

    count = workers if workers is not None else min(2, os.cpu_count() or 1)
    one = partial(_collect_one, methods=list(methods))
    progress = partial(tqdm, total=len(scenarios), desc="fit", unit="scenario",
                       file=sys.stderr, disable=None)
    if count <= 1 or len(scenarios) <= 1:
        return list(progress(map(one, scenarios)))
    with ProcessPoolExecutor(count, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(progress(pool.map(one, scenarios)))
