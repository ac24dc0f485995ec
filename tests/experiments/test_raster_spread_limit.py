"""The raster's "alike at every point" limit follows the sample: the paper's 10 %, or what sampling alone gives."""

from __future__ import annotations

import numpy as np

from hexapole_bringup.raster_scan import spread_limit


def test_long_runs_keep_the_papers_ten_percent():
    assert spread_limit(0.022, 75) == 0.10  # the full raster: 75 points of 1000 frames


def test_short_runs_get_the_spread_sampling_alone_gives():
    limit = spread_limit(0.071, 8)  # the quick raster: 8 points of 250 frames
    assert 0.12 < limit < 0.15
    rng = np.random.default_rng(11)  # and sampling alone stays under it as often as the false-alarm rate says
    trials = 20_000
    stds = 1.0 + 0.071 * rng.standard_normal((trials, 8))
    cv = stds.std(axis=1) / stds.mean(axis=1)
    rate = np.mean(cv >= limit)
    assert rate < 1e-3 + 4 * np.sqrt(1e-3 / trials)  # at most the design's 1e-3, within 4 SE of a binomial count
