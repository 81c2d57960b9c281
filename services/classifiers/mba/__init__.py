"""MBA, the model-based approach (paper §2.2): object tracker, PEMD and PDMD, and the test of
which edge ends are the object's own corners (§3.2 limitation 2).

``pemd_over_history`` is the endpoint-history core of procedure MBA-PEMD that CBA's
time-based PEMD (§2.3.3) reuses.
"""

from .classifier import MbaClassifier, MbaConfig, TrackDecision
from .ends import NO_EVIDENCE, EndConfig, EndInfo, examine_ends
from .pdmd import PdmdConfig, pdmd_certainty, pdmd_line_rates, pdmd_partial, pdmd_rates
from .pemd import PemdConfig, PemdResult, crossing_ratio, n_th_samples, pemd_over_history
from .tracker import ObjectTracker, Track, TrackerConfig, TrackPoint

__all__ = [
    "NO_EVIDENCE",
    "EndConfig",
    "EndInfo",
    "MbaClassifier",
    "MbaConfig",
    "ObjectTracker",
    "PdmdConfig",
    "PemdConfig",
    "PemdResult",
    "Track",
    "TrackDecision",
    "TrackPoint",
    "TrackerConfig",
    "crossing_ratio",
    "examine_ends",
    "n_th_samples",
    "pdmd_certainty",
    "pdmd_line_rates",
    "pdmd_partial",
    "pdmd_rates",
    "pemd_over_history",
]
