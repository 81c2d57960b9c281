"""Scoring dynamic outputs against people that others labelled (issue #11), metres.

leg_tracker-style labels give, for some scans, the positions of a walking person's legs (laser
frame, metres). The rule (docs/protocol.md, "Scoring against labels"):

- the *person* is the mean of the labelled legs;
- a dynamic output within ``person_hit_m`` (0.6 m) of the person or ``leg_hit_m`` (0.35 m)
  of a leg is a *hit*; the frame is a true positive when it has at least one hit, a false
  negative when it has none;
- a dynamic output farther than ``false_alarm_m`` (1.2 m) from every leg and from the person
  is a *false alarm* (one per output); outputs between the two radii count neither way;
- only labelled scans count, and the first ``skip_first`` (3) scans of each run of
  consecutive labelled scans are skipped (every method needs a few samples to see motion);
- recall = TP / frames, false alarms per frame = FA / frames, precision = TP / (TP + FA),
  F1 = 2 TP / (2 TP + FA + FN): TP and FN count frames (one person per frame), FA counts
  outputs, as design §7 counts objects and reports. A zero denominator gives 1.0.

For recordings without labels, :func:`count_outputs` gives dynamic outputs per scan, e.g. the
ones a background model puts on the static structure, or all of them where nothing moves.

Pure numpy; nothing of dynobs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["LabelRule", "LabelScore", "frame_outcome", "output_classes", "score_labelled",
           "scored_frames"]


@dataclass(frozen=True)
class LabelRule:
    person_hit_m: float = 0.6
    leg_hit_m: float = 0.35
    false_alarm_m: float = 1.2
    skip_first: int = 3

    def __post_init__(self) -> None:
        if not (self.leg_hit_m > 0 and self.person_hit_m > 0
                and max(self.leg_hit_m, self.person_hit_m) <= self.false_alarm_m):
            raise ValueError("need 0 < leg_hit_m, person_hit_m <= false_alarm_m")
        if self.skip_first < 0:
            raise ValueError("skip_first: must be >= 0")


def scored_frames(labelled: Sequence[int], skip_first: int = 3) -> list[int]:
    """The labelled scan indices that count: each run of consecutive indices without its first
    `skip_first`."""
    out: list[int] = []
    run = 0
    prev: int | None = None
    for i in sorted(set(int(x) for x in labelled)):
        run = run + 1 if prev is not None and i == prev + 1 else 0
        if run >= skip_first:
            out.append(i)
        prev = i
    return out


def output_classes(outputs_m: np.ndarray, legs_m: np.ndarray, rule: LabelRule = LabelRule()
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per output of one labelled frame, by the module's rule: (hit, far), two (K,) masks.
    `hit`: within ``person_hit_m`` of the person (the legs' mean) or ``leg_hit_m`` of a leg;
    `far`: beyond ``false_alarm_m`` of every leg and of the person (a dynamic one there is a
    false alarm). An output that is neither is not judged. `outputs_m` (K, 2), `legs_m`
    (L >= 1, 2), metres in one frame."""
    out = np.asarray(outputs_m, dtype=np.float64).reshape(-1, 2)
    legs = np.asarray(legs_m, dtype=np.float64).reshape(-1, 2)
    if legs.shape[0] == 0:
        raise ValueError("a labelled frame needs at least one leg")
    person = legs.mean(axis=0)
    d_person = np.linalg.norm(out - person, axis=1)
    d_leg = np.linalg.norm(out[:, None, :] - legs[None, :, :], axis=2).min(axis=1)
    hit = (d_person <= rule.person_hit_m) | (d_leg <= rule.leg_hit_m)
    far = (d_person > rule.false_alarm_m) & (d_leg > rule.false_alarm_m)
    return hit, far


def frame_outcome(outputs_m: np.ndarray, legs_m: np.ndarray, rule: LabelRule = LabelRule()
                  ) -> tuple[bool, int]:
    """(hit, false alarms) of one labelled frame: `outputs_m` (K, 2) dynamic outputs, `legs_m`
    (L >= 1, 2) labelled legs, both metres in one frame."""
    hit, far = output_classes(outputs_m, legs_m, rule)
    return bool(hit.any()), int(far.sum())


@dataclass(frozen=True)
class LabelScore:
    frames: int
    tp: int
    fn: int
    fa: int
    recall: float
    fa_per_frame: float
    precision: float
    f1: float

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den else 1.0


def score_labelled(
    outputs_m: Mapping[int, np.ndarray],
    labels_m: Mapping[int, np.ndarray],
    rule: LabelRule = LabelRule(),
) -> LabelScore:
    """Score dynamic outputs per scan index (`outputs_m`, missing = none) against labelled legs
    per scan index (`labels_m`) by the module's rule."""
    tp = fa = 0
    frames = scored_frames(list(labels_m), rule.skip_first)
    for i in frames:
        hit, false_alarms = frame_outcome(outputs_m.get(i, np.zeros((0, 2))), labels_m[i], rule)
        tp += int(hit)
        fa += false_alarms
    n = len(frames)
    fn = n - tp
    return LabelScore(
        frames=n, tp=tp, fn=fn, fa=fa, recall=_ratio(tp, n), fa_per_frame=_ratio(fa, n) if n
        else 0.0, precision=_ratio(tp, tp + fa), f1=_ratio(2 * tp, 2 * tp + fa + fn),
    )


def count_outputs(outputs_m: Mapping[int, np.ndarray], scans: int) -> tuple[int, float]:
    """(total dynamic outputs, outputs per scan) over `scans` scans."""
    total = sum(int(np.asarray(v).reshape(-1, 2).shape[0]) for v in outputs_m.values())
    return total, (total / scans if scans else 0.0)
