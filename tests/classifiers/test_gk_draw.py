"""GK's k-means++ draw is ``Generator.choice(n, p=p)``: the same index and generator state."""

from __future__ import annotations

import numpy as np

from services.classifiers.cba.gk import _draw


def test_draw_equals_generator_choice() -> None:
    source = np.random.default_rng(11)
    for trial in range(500):
        n = int(source.integers(1, 200))
        w = source.random(n) ** 3
        w[source.random(n) < 0.3] = 0.0  # zeros anywhere, the end included
        if w.sum() == 0.0:
            w[-1] = 1.0
        p = w / w.sum()
        ours, theirs = np.random.default_rng(trial), np.random.default_rng(trial)
        for _ in range(3):
            assert _draw(ours, p) == int(theirs.choice(n, p=p))
        assert ours.random() == theirs.random()  # the same state after


def test_draw_with_a_non_finite_p_is_choice_and_its_error() -> None:
    p = np.array([0.5, np.nan, 0.5])
    for draw in (lambda r: _draw(r, p), lambda r: r.choice(3, p=p)):
        try:
            draw(np.random.default_rng(0))
        except ValueError as exc:
            assert "NaN" in str(exc) or "nan" in str(exc)
        else:
            raise AssertionError("a NaN probability must be refused")
