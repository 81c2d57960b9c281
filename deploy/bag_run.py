"""``dynobs run --bag PATH``: the service graph with a recording as its sensor (issue #11).

:func:`bag_graph` turns the graph for a bag run: the ``simulator`` entry becomes the bag
source (``services.bag.node``, under the simulator's name: its slot in lockstep, launch
files and status), publishing ``sim/scan`` and ``sim/odom`` and no ``sim/truth``; the
odometry/map builder starts at (0, 0, 0) (``--start 0,0,0``, the laser frame of the first
scan); services that need a goal (the avoidance controller) are left out, since a recording
cannot be steered; fusion gets :func:`deploy.bag_fusion.fusion_settings` as ``[params]``
(the vote rule, the background model for a parked scanner), the same as ``dynobs eval --bag``
in process. Every other service runs as it does on a scenario.

There is no ground truth, so no score table; ``dynobs eval --bag RAW --labels LABELS``
scores against labels, and ``--record`` keeps the run for ``render`` and for scoring.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from deploy.graph import Graph, load_graph
from deploy.run_plan import SIMULATOR, RunOptions, loadable_methods, plan
from deploy.supervisor import say, warn

if TYPE_CHECKING:
    from services.bag.source import BagConfig, BagPlayback

BAG_MODULE = "services.bag.node"


def node_args(config: BagConfig, topic: str) -> tuple[str, ...]:
    """The bag source's command-line arguments for `config` (the topic already chosen)."""
    args = [str(config.path.resolve()), "--scan-topic", topic, "--odom", config.odom,
            "--px-per-m", repr(float(config.px_per_m))]
    if config.odom_topic is not None:
        args += ["--odom-topic", config.odom_topic]
    if config.start or config.stop is not None:
        args += ["--scans", f"{config.start}:{'' if config.stop is None else config.stop}"]
    return tuple(args)


def bag_graph(graph: Graph, opts: RunOptions, playback: BagPlayback) -> Graph:
    """`graph` with the bag source in the simulator's place (module docstring)."""
    from deploy.bag_fusion import classifier_settings, fusion_settings

    assert opts.bag is not None
    sim = graph.service(SIMULATOR)
    source = replace(
        sim, module=BAG_MODULE, doc="Plays a ROS recording's LaserScans as scan and odometry.",
        args=node_args(opts.bag, playback.topic), inputs=(),
        outputs=tuple(p for p in sim.outputs if p.key != "sim/truth"),
        run_params=tuple((f, s) for f, s in sim.run_params if s != "has_controller"),
    )
    services = []
    for s in graph.services:
        if s.name == SIMULATOR:
            services.append(source)
        elif s.needs_goal:
            continue
        elif s.name == "odometry":
            services.append(replace(s, args=("--start", "0,0,0")))
        else:
            services.append(s)
    g = replace(graph, services=tuple(services))
    return g.with_params({"fusion": fusion_settings(playback, opts.fusion_rule),
                          **classifier_settings(playback)})


def prepare_bag(opts: RunOptions) -> tuple[None, list[str], Graph] | int:
    """The methods and graph of a bag run, or 2 after printing why the input is unusable."""
    from services.bag.reader import BagError
    from services.bag.source import load_bag

    assert opts.bag is not None
    try:
        playback = load_bag(opts.bag)
        methods = loadable_methods(opts.methods)
        g, warnings = plan(bag_graph(load_graph(opts.graph), opts, playback), opts, methods)
    except (BagError, ValueError) as exc:
        warn(f"error: {exc}")
        return 2
    for w in warnings:
        warn(f"warning: {w}")
    facts = playback.describe()
    say(f"bag {playback.path.name}: {facts['scans']} scans of {playback.topic} "
        f"({facts['beams']} beams, every {playback.sample_period_s:.3f} s), "
        f"{playback.px_per_m:g} px/m, odometry: {playback.odometry}"
        + ("; the scanner is taken as stationary, world frame = its laser frame"
           if playback.stationary else "")
        + _cba_stride_note(playback, methods))
    return None, methods, g


def _cba_stride_note(playback: BagPlayback, methods: Sequence[str]) -> str:
    """The run header's word on both CBAs' beam stride, when one of them runs and it is > 1."""
    from deploy.bag_fusion import beam_stride, every_kth_beam

    stride = beam_stride(playback)
    running = [m for m in methods if m in ("cba1", "cba2")]
    if stride <= 1 or not running:
        return ""
    return (f"; {' and '.join(running)} cluster {every_kth_beam(stride)} "
            "(docs/decisions/cba-laser-beam-stride.md)")
