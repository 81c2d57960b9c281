"""MBA-PDMD (paper §2.2.2, Eqs. 1–3) on plain arrays: rates of decrease and certainty."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.classifiers.mba.pdmd import PdmdConfig, pdmd_certainty, pdmd_partial, pdmd_rates

CFG = PdmdConfig()


def arc(samples: int, speed_px: float, turn_deg: float, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Robot centres along an arc with the architecture's kinematics."""
    x, y, th = start
    out = [(x, y)]
    dth = math.radians(turn_deg)
    for _ in range(samples - 1):
        x += speed_px * math.cos(th + dth / 2)
        y += speed_px * math.sin(th + dth / 2)
        th += dth
        out.append((x, y))
    return np.array(out)


def run_certainty(t, centers, robot, config: PdmdConfig = CFG) -> list[float]:
    """Sliding windows of N samples, certainty carried from window to window."""
    n = config.window_samples
    partials: list[float] = []
    out = []
    for end in range(n, len(t) + 1):
        s_bar, s_hat = pdmd_rates(t[end - n : end], centers[end - n : end], robot[end - n : end])
        partials.append(pdmd_partial(s_bar, s_hat, config))
        out.append(pdmd_certainty(partials, config))
    return out


def test_rates_are_rates_of_decrease() -> None:
    # Robot drives at 3 px/sample straight at a static object: both rates are +3.
    t = np.arange(5)
    robot = np.stack([3.0 * t, 0 * t], axis=1).astype(float)
    centers = np.tile([60.0, 0.0], (5, 1))
    s_bar, s_hat = pdmd_rates(t, centers, robot)
    assert s_bar == pytest.approx(3.0)
    assert s_hat == pytest.approx(3.0)
    assert pdmd_partial(s_bar, s_hat) == 0.0


@pytest.mark.parametrize("psi_deg", [0.0, 30.0, 75.0, 90.0, 120.0, 180.0])
def test_s_hat_is_eq1_for_a_static_point_and_near_the_small_c_form(psi_deg: float) -> None:
    # Robot moves c = 3.2 px along +x and ends with the object at angle ψ, distance 15 px.
    c, d_now = 3.2, 15.0
    psi = math.radians(psi_deg)
    robot = np.array([[0.0, 0.0], [c, 0.0]])
    obj = robot[1] + d_now * np.array([math.cos(psi), math.sin(psi)])
    centers = np.vstack([obj, obj])
    s_bar, s_hat = pdmd_rates([0, 1], centers, robot)
    assert s_hat == pytest.approx(s_bar, abs=1e-9)  # exact for a static point
    d_prev = float(np.linalg.norm(obj - robot[0]))
    small_c = c * math.cos(psi)
    assert abs(s_hat - small_c) <= c**2 / (2 * (d_prev - c)) + 1e-12


@pytest.mark.parametrize("turn_deg", [-12.0, 6.0, 12.0])
def test_static_object_passed_on_an_arc_stays_static(turn_deg: float) -> None:
    rng = np.random.default_rng(5)
    robot = arc(25, 3.2, turn_deg)
    t = np.arange(len(robot))
    # Beside the path, 12-60 px from the robot throughout.
    obj = np.array([30.0, -15.0 if turn_deg > 0 else 15.0])
    assert np.hypot(*(robot - obj).T).min() > 12.0
    # The seen centre wanders by a couple of px as different beams hit the object.
    centers = obj + rng.normal(0.0, 0.8, (len(t), 2))
    certainties = run_certainty(t, centers, robot)
    assert max(certainties) < 1.0


def test_approaching_object_turns_dynamic_within_three_samples_of_certainty() -> None:
    # 0.8 px/sample of extra approach (half of Δ) while the robot turns on an arc.
    robot = arc(12, 3.0, 9.0)
    t = np.arange(len(robot))
    start = np.array([-20.0, 60.0])
    heading = (robot[0] - start) / np.linalg.norm(robot[0] - start)
    centers = start + 0.8 * t[:, None] * heading
    certainties = run_certainty(t, centers, robot)
    first_partial = next(i for i, c in enumerate(certainties) if c > 0)
    first_full = next(i for i, c in enumerate(certainties) if c >= 1.0)
    assert first_full - first_partial <= 2  # certainty in 3 successive samples reaches 1


def test_fast_approach_is_dynamic_at_once() -> None:
    robot = arc(6, 3.0, -10.0)
    t = np.arange(len(robot))
    centers = np.array([0.0, 80.0]) + np.array([0.0, -3.5]) * t[:, None]
    s_bar, s_hat = pdmd_rates(t[:5], centers[:5], robot[:5])
    assert s_bar - s_hat > CFG.delta_px
    assert pdmd_certainty([pdmd_partial(s_bar, s_hat)]) == 1.0


def test_certainty_accumulates_over_three_successive_samples_and_resets() -> None:
    assert pdmd_partial(1.0, 0.2) == pytest.approx(0.5)
    assert pdmd_partial(0.2, 0.2) == 0.0
    assert pdmd_partial(3.0, 1.3) > 1.0  # Eq. (2) by itself: s̄ > ŝ + Δ
    assert pdmd_certainty([0.5]) == pytest.approx(0.5)
    assert pdmd_certainty([0.5, 0.5]) == pytest.approx(1.0)
    assert pdmd_certainty([0.9, 0.9]) == 1.0  # capped
    assert pdmd_certainty([0.9, 0.9, 0.0]) == 0.0  # the run broke: reset
    assert pdmd_certainty([0.0, 0.3]) == pytest.approx(0.3)
    assert pdmd_certainty([1.2]) == 1.0
    # Only the last three successive samples count: a small steady bias never certifies.
    assert pdmd_certainty([0.3] * 10) == pytest.approx(0.9)
    assert pdmd_certainty([0.3] * 10, PdmdConfig(certainty_samples=4)) == 1.0


def test_receding_object_is_left_alone() -> None:
    t = np.arange(5)
    robot = np.zeros((5, 2))
    centers = np.stack([30.0 + 4.0 * t, 0 * t], axis=1).astype(float)
    s_bar, s_hat = pdmd_rates(t, centers, robot)
    assert s_bar == pytest.approx(-4.0)
    assert pdmd_certainty([0.7, pdmd_partial(s_bar, s_hat)]) == 0.0


def test_bad_inputs_and_config() -> None:
    with pytest.raises(ValueError, match="at least two"):
        pdmd_rates([0], [[1.0, 1.0]], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="equal lengths"):
        pdmd_rates([0, 1], [[1.0, 1.0]], [[0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="increasing"):
        pdmd_rates([1, 1], [[1.0, 1.0]] * 2, [[0.0, 0.0]] * 2)
    with pytest.raises(ValueError, match="delta_px"):
        PdmdConfig(delta_px=0.0)
    with pytest.raises(ValueError, match="window_samples"):
        PdmdConfig(window_samples=1)
    with pytest.raises(ValueError, match="certainty_samples"):
        PdmdConfig(certainty_samples=0)


def _vectorised_pdmd_rates(t, centers, robot) -> tuple[float, float]:
    """The array form of Eqs. (1)-(3) that pdmd_rates computes in plain floats (the oracle of
    the test below: the float loop exists for speed and must round exactly like this)."""
    t = np.asarray(t, dtype=float)
    elapsed = float(t[-1] - t[0])
    to_object = centers - robot
    d = np.hypot(to_object[:, 0], to_object[:, 1])
    motion = np.diff(robot, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.nan_to_num(to_object[1:] / d[1:, None])
    c_cos = motion[:, 0] * unit[:, 0] + motion[:, 1] * unit[:, 1]
    c_sin = motion[:, 0] * unit[:, 1] - motion[:, 1] * unit[:, 0]
    d_prev = d[:-1]
    radicand = (d_prev - c_sin) * (d_prev + c_sin)
    d_hat = np.where(radicand >= 0.0, -c_cos + np.sqrt(np.maximum(radicand, 0.0)), d_prev - c_cos)
    return float(d[0] - d[-1]) / elapsed, float(np.sum(d_prev - d_hat)) / elapsed


def test_float_loop_rounds_exactly_like_the_array_form() -> None:
    rng = np.random.default_rng(3)
    for trial in range(300):
        n = int(rng.integers(2, 8))
        t = np.cumsum(rng.integers(1, 3, n))
        robot = np.cumsum(rng.normal(0.0, 3.0, (n, 2)), axis=0)
        centers = robot[-1] + rng.normal(0.0, 20.0 if trial % 3 else 2.0, (n, 2))
        if trial % 10 == 0:
            centers[1] = robot[1]  # the robot's centre on the object's: zero distance
        assert pdmd_rates(t, centers, robot) == _vectorised_pdmd_rates(t, centers, robot)
