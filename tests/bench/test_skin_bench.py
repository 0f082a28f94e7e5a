"""The skinning benchmark's CoR/LBS estimator (animkit.bench.skin._paired_ratio)."""

import pytest

from animkit.bench.skin import _paired_ratio


def test_paired_ratio_is_the_median_of_same_round_ratios():
    rounds = {"lbs": [1.0, 2.0, 4.0, 1.0, 1.0], "cor": [1.3, 2.6, 5.2, 1.3, 1.5]}
    assert _paired_ratio(rounds, "cor", "lbs") == pytest.approx(1.3)


def test_a_load_swing_over_rounds_moves_both_sides_of_a_pair():
    # A 3x slowdown in rounds 2-3 while CoR ran, and in round 3 while LBS ran: the ratio of the
    # medians would read 3.9; the rounds where both ran in the same conditions read 1.3.
    rounds = {"lbs": [1.0, 1.0, 3.0], "cor": [1.3, 3.9, 3.9]}
    assert _paired_ratio(rounds, "cor", "lbs") == pytest.approx(1.3)
