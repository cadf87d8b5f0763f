"""Kinematic and effective-width metrics against constructed profiles and synthetic end points with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fittsctl.metrics import (
    EFFECTIVE_WIDTH_PER_SD,
    effective_index,
    spread_of_covariance,
    spread_of_samples,
    task_axis,
    velocity_peak,
)


def _along_y(speed: np.ndarray) -> np.ndarray:
    """A hand velocity (K, 2) of the given speed, rotated off the axes so the norm matters."""
    return np.column_stack([0.6 * speed, -0.8 * speed])


def test_a_sampled_parabola_gives_its_exact_vertex_on_non_uniform_nodes():
    time = np.array([0.0, 0.05, 0.12, 0.2, 0.31, 0.37, 0.5])
    true_time, true_speed = 0.23, 1.4
    speed = true_speed - 6.0 * (time - true_time) ** 2
    peak_speed, normalized = velocity_peak(time, _along_y(speed))
    assert normalized * 0.5 == pytest.approx(true_time, abs=1e-12)
    assert peak_speed == pytest.approx(true_speed, abs=1e-12)
    # the largest sample (t = 0.2, 1.3946 m/s) is not the peak
    assert abs(time[np.argmax(speed)] - true_time) > 0.02


@pytest.mark.parametrize("nodes", [21, 41])
def test_a_smooth_peak_between_nodes_is_found_far_below_the_node_spacing(nodes: int):
    time = np.linspace(0.0, 0.4, nodes)
    spacing = time[1] - time[0]
    profiles = [(1.2 * np.exp(-0.5 * ((time - centre) / 0.06) ** 2), centre, 1.2) for centre in (0.1337, 0.2135, 0.2777)]
    # a skewed sine: sin(pi (t / 0.4)^0.8) peaks at 1 when (t / 0.4)^0.8 = 1/2
    profiles.append((np.sin(np.pi * (time / 0.4) ** 0.8), 0.4 * 0.5 ** (1 / 0.8), 1.0))
    for speed, peak_time, peak_speed in profiles:
        found_speed, normalized = velocity_peak(time, _along_y(speed))
        node_error = abs(time[np.argmax(speed)] - peak_time)
        assert node_error > 0.1 * spacing  # the true peak is between nodes
        assert abs(normalized * 0.4 - peak_time) < 0.05 * spacing
        assert found_speed == pytest.approx(peak_speed, abs=2e-3)


def test_a_peak_at_the_first_or_last_sample_is_that_sample():
    time = np.array([0.0, 0.1, 0.25, 0.3])
    rising = np.array([0.1, 0.4, 0.9, 1.0])
    assert velocity_peak(time, _along_y(rising)) == pytest.approx((1.0, 1.0))
    assert velocity_peak(time + 2.0, _along_y(rising[::-1])) == pytest.approx((1.0, 0.0))


def test_two_equal_top_samples_put_the_peak_midway_and_repeated_times_keep_the_sample():
    # the parabola through (0, 0), (0.1, 1), (0.2, 1): vertex at t = 0.15, speed 1.125
    assert velocity_peak(np.array([0.0, 0.1, 0.2, 0.4]), _along_y(np.array([0.0, 1.0, 1.0, 0.0]))) == pytest.approx((1.125, 0.375))
    # a repeated time (two samples at one instant) has no parabola through it
    assert velocity_peak(np.array([0.0, 0.1, 0.1, 0.4]), _along_y(np.array([0.0, 0.5, 1.0, 0.2]))) == pytest.approx((1.0, 0.25))


def test_spread_of_samples_projects_on_the_task_axis():
    start, target = np.array([0.02, 0.30]), np.array([0.10, 0.36])  # the axis (0.8, 0.6)
    axis, normal = np.array([0.8, 0.6]), np.array([-0.6, 0.8])
    assert task_axis(start, target) == pytest.approx(axis)
    along = np.array([0.095, 0.102, 0.099, 0.104, 0.100])
    across = np.array([0.03, -0.02, 0.01, 0.05, -0.04])  # spread across the axis does not count
    end_points = start + np.outer(along, axis) + np.outer(across, normal)
    amplitude, sd = spread_of_samples(end_points, start, target)
    assert amplitude == pytest.approx(along.mean(), abs=1e-12)
    assert sd == pytest.approx(math.sqrt(np.sum((along - along.mean()) ** 2) / 4), rel=1e-10)
    assert math.isnan(spread_of_samples(end_points[:1], start, target)[1])


def test_spread_of_many_random_samples_is_their_generating_sd():
    rng = np.random.default_rng(7)
    start, target = np.array([0.0, 0.30]), np.array([0.0, 0.45])
    end_points = np.column_stack([rng.normal(0.0, 0.02, 20000), rng.normal(0.447, 0.005, 20000)])
    amplitude, sd = spread_of_samples(end_points, start, target)
    assert sd == pytest.approx(0.005, rel=0.02) and amplitude == pytest.approx(0.147, abs=1e-4)


def test_spread_of_a_covariance_is_the_variance_along_the_axis():
    start, target = np.array([0.0, 0.30]), np.array([0.09, 0.42])  # axis (0.6, 0.8)
    covariance = np.array([[4e-6, 1e-6], [1e-6, 9e-6]])
    amplitude, sd = spread_of_covariance([0.087, 0.418], covariance, start, target)
    assert amplitude == pytest.approx(0.6 * 0.087 + 0.8 * 0.118, abs=1e-12)
    assert sd == pytest.approx(math.sqrt(0.36 * 4e-6 + 2 * 0.48 * 1e-6 + 0.64 * 9e-6), rel=1e-12)


def test_effective_index_is_iso_9241_411():
    width, identifier = effective_index(0.15, 0.005)
    assert EFFECTIVE_WIDTH_PER_SD == 4.133 and width == pytest.approx(0.020665)
    assert identifier == pytest.approx(math.log2(0.15 / 0.020665 + 1))
    assert math.isnan(effective_index(0.15, 0.0)[1]) and math.isnan(effective_index(0.15, math.nan)[1])
