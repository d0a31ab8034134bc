"""The normalised score against hand-computed values."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cbfsweep.results.score import normalised_scores, score_frame


def test_hand_computed_example():
    # good runs: effort 100, 200; tsep 2, 1  -> minima 100 and 1
    effort = np.array([100.0, 200.0, 50.0])
    tsep = np.array([2.0, 1.0, 0.1])
    good = np.array([True, True, False])  # the third collided: cheap but worthless
    s = normalised_scores(effort, tsep, good)
    assert s == pytest.approx([0.5 * 1 + 0.5 * 0.5, 0.5 * 0.5 + 0.5 * 1, 0.0])


def test_no_good_run_scores_zero():
    assert np.all(normalised_scores(np.ones(3), np.ones(3), np.zeros(3, bool)) == 0)


def test_best_possible_run_scores_one_and_scores_are_in_unit_interval():
    rng = np.random.default_rng(0)
    effort = rng.uniform(1, 10, 50)
    tsep = rng.uniform(0.1, 5, 50)
    good = rng.uniform(size=50) < 0.6
    effort[3], tsep[3], good[3] = 0.5, 0.05, True
    s = normalised_scores(effort, tsep, good)
    assert s[3] == 1.0
    assert np.all((s[good] > 0) & (s[good] <= 1)) and np.all(s[~good] == 0)


def test_scenario_normalisation_is_per_radius():
    runs = pd.DataFrame(
        {
            "scenario_hash": "x",
            "r_o": [0.1, 0.1, 0.2, 0.2],
            "good_run": True,
            "ctrl_effort": [10.0, 20.0, 100.0, 200.0],
            "track_sep": [1.0, 1.0, 1.0, 1.0],
        }
    )
    per_radius = score_frame(runs)
    assert per_radius.tolist() == pytest.approx([1.0, 0.75, 1.0, 0.75])
    glob = score_frame(runs, normalise="global")
    assert glob.tolist() == pytest.approx([1.0, 0.75, 0.55, 0.525])
