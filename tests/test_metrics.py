"""The settling band: the larger of 2 % of the step and a noise floor of 2 sigma."""

import math

import numpy as np
import pytest

from auv_plant_sim.metrics.step import format_settling, settling_band, step_response_metrics

pytestmark = pytest.mark.pure


def test_band_is_the_larger_of_two_percent_and_the_noise_floor():
    assert settling_band(3.048, 0.0) == (pytest.approx(0.06096), '2 % of step')
    band, rule = settling_band(-3.048, 0.1524 / math.sqrt(3))
    assert band == pytest.approx(2 * 0.1524 / math.sqrt(3)) and rule.startswith('noise floor')
    assert settling_band(100.0, 0.1)[1] == '2 % of step'      # a large step: 2 % is wider
    with pytest.raises(ValueError, match='noise_std'):
        settling_band(1.0, -0.1)


def test_a_response_settled_into_sonar_noise_settles_where_it_entered_the_noise():
    # a 3 m step reached at 8 s, then the position jitters uniformly +-0.15 m (sigma 0.087 m):
    # the 2 % band (0.06 m) is inside the jitter, so it "settles" only at the last quiet spell
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 60.0, 0.05)
    sigma = 0.1524 / math.sqrt(3)
    x = np.where(t < 8.0, -3.0 * (1.0 - t / 8.0), 0.0) + np.where(
        t >= 8.0, rng.uniform(-0.1524, 0.1524, t.size), 0.0)
    plain = step_response_metrics(t, x, 0.0, -3.0)
    noisy = step_response_metrics(t, x, 0.0, -3.0, noise_std=sigma)
    assert plain['settling_band_rule'] == '2 % of step'
    assert plain['settling_time_s'] is None or plain['settling_time_s'] > 50.0
    assert noisy['settling_band'] == pytest.approx(2 * sigma)
    assert 7.5 < noisy['settling_time_s'] <= 8.05
    assert 'noise floor' in format_settling(noisy) and '+-0.176 m' in format_settling(noisy)
    assert format_settling({'settling_time_s': None}) == 'not settled'
