"""The pose estimator: odometry prediction is the exact arc; fixes pull it in; outliers are gated."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.errors import ConfigError
from fleet.estimator import EstimatorParams, PoseEstimator
from fleet.kinematics import step, wrap_angle

L = 0.235


def _wheels(v: float, w: float, T: float) -> tuple[float, float]:
    return (v - w * L / 2) * T, (v + w * L / 2) * T


def test_prediction_is_the_exact_unicycle_step() -> None:
    est = PoseEstimator(EstimatorParams(wheelbase_m=L))
    est.update_position(1.0, 2.0, 0.01)
    est.set_heading(0.3, 0.01)
    truth = (1.0, 2.0, 0.3)
    for k in range(200):
        v, w = 0.3, 0.4 * math.sin(0.05 * k)
        est.predict(*_wheels(v, w, 0.05))
        truth = step(*truth, v, w, 0.05)
    x, y, th = est.pose()
    assert math.hypot(x - truth[0], y - truth[1]) < 1e-9
    assert abs(wrap_angle(th - truth[2])) < 1e-9


def test_odometry_only_uncertainty_grows_and_fixes_shrink_it() -> None:
    est = PoseEstimator()
    est.update_position(0.0, 0.0, 0.02)
    est.set_heading(0.0, 0.01)
    s0 = est.position_std_m()
    for _ in range(100):
        est.predict(*_wheels(0.4, 0.0, 0.05))
    grown = est.position_std_m()
    assert grown > s0
    est.update_position(2.0, 0.0, 0.02)
    assert est.position_std_m() < grown


def test_noisy_fixes_are_filtered_below_their_own_noise() -> None:
    """A robot on a curve, fixes at 10 Hz with 2 cm noise, odometry with 1 % wheel error."""
    rng = np.random.default_rng(3)
    est = PoseEstimator(EstimatorParams(wheelbase_m=L))
    truth = (0.0, 0.0, 0.0)
    est.update_position(0.0, 0.0, 0.02)
    est.set_heading(0.0, 0.02)
    errs = []
    for k in range(1200):
        v, w = 0.3, 0.2
        dl, dr = _wheels(v, w, 0.05)
        est.predict(dl * (1 + 0.01 * rng.standard_normal()), dr * (1 + 0.01 * rng.standard_normal()))
        truth = step(*truth, v, w, 0.05)
        if k % 2 == 0:
            est.update_position(truth[0] + 0.02 * rng.standard_normal(), truth[1] + 0.02 * rng.standard_normal(), 0.02)
        if k > 200:
            x, y, _ = est.pose()
            errs.append(math.hypot(x - truth[0], y - truth[1]))
    rms = math.sqrt(float(np.mean(np.square(errs))))
    assert rms < 0.02 * math.sqrt(2), rms  # better than one raw fix (2-D error of 2 cm per axis)
    assert abs(wrap_angle(est.pose()[2] - truth[2])) < 0.05  # heading observable from motion


def test_a_multipath_jump_is_rejected_then_trusted_when_it_persists() -> None:
    p = EstimatorParams(max_rejected_in_row=3)
    est = PoseEstimator(p)
    est.update_position(0.0, 0.0, 0.02)
    est.set_heading(0.0, 0.01)
    assert not est.update_position(5.0, 0.0, 0.02)
    assert est.fixes_rejected == 1
    assert est.pose()[0] == pytest.approx(0.0)
    assert not est.update_position(5.0, 0.0, 0.02)
    assert est.update_position(5.0, 0.0, 0.02)  # third in a row: re-initialised on it
    assert est.pose()[0] == pytest.approx(5.0)


def test_first_heading_sets_it_later_ones_correct_it() -> None:
    est = PoseEstimator()
    est.update_position(0.0, 0.0, 0.02)
    assert not est.heading_known
    assert est.update_heading(1.0, 0.05)
    assert est.heading_known and est.pose()[2] == pytest.approx(1.0)
    est.update_heading(1.1, 0.05)
    assert 1.0 < est.pose()[2] < 1.1
    # across the +-pi seam the innovation is wrapped
    est.set_heading(math.pi - 0.01, 0.05)
    est.update_heading(-math.pi + 0.01, 0.05)
    assert abs(abs(est.pose()[2]) - math.pi) < 0.02


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.01, 0.0])
def test_bad_measurements_are_ignored(bad: float) -> None:
    est = PoseEstimator()
    assert not est.update_position(0.0, 0.0, bad)
    assert not est.ready
    if not math.isfinite(bad):
        assert not est.update_position(bad, 0.0, 0.02)
        assert not est.update_heading(bad, 0.05)


def test_bad_params_name_the_field() -> None:
    with pytest.raises(ConfigError, match="estimator.wheelbase_m"):
        EstimatorParams(wheelbase_m=0.0)
