"""The report statistics on hand-made cases with known answers."""

import math

import numpy as np
import pytest

from mbmarl.reporting import stats

# d = [1, 2, 3]: mean 2, sd 1, t = 2 sqrt(3) on 2 degrees of freedom, whose CDF is closed-form
T = 2 * math.sqrt(3)
P_T2 = 2 * (1 - (0.5 + T / (2 * math.sqrt(T**2 + 2))))  # 0.0742


def test_paired_t_known_answer():
    r = stats.paired([11, 22, 33], [10, 20, 30])
    assert r["p"] == pytest.approx(P_T2, rel=1e-9)
    assert (r["wins"], r["losses"], r["ties"]) == (3, 0, 0)
    assert r["mean_difference"] == pytest.approx(2.0)
    assert r["test"] == "paired t"


def test_pairing_finds_what_welch_cannot():
    """A consistent small gain on seeds that differ a lot: paired, it is clear; unpaired,
    the seed-to-seed spread hides it."""
    base = np.array([0.1, 0.3, 0.5, 0.7, 0.9, 0.2, 0.4, 0.6, 0.8, 1.0])
    gain = np.array([0.05, 0.06, 0.04, 0.05, 0.07, 0.05, 0.04, 0.06, 0.05, 0.05])
    a, b = base + gain, base
    assert stats.paired(a, b)["p"] < 1e-6
    assert stats.welch(a, b)["p"] > 0.5
    assert stats.compare(a, b, same_seeds=False)["test"].startswith("Welch")


def test_wilcoxon_exact_when_every_seed_wins():
    r = stats.paired(np.arange(10) + 1.0, np.zeros(10))
    assert r["p_wilcoxon"] == pytest.approx(2 / 2**10)


def test_paired_drops_a_pair_with_a_missing_side():
    r = stats.paired([1.0, None, 3.0, 4.0], [0.0, 5.0, None, 2.0])
    assert r["n"] == [2, 2] and r["a_mean"] == pytest.approx(2.5)


def test_paired_degenerate_cases():
    assert stats.paired([1, 2, 3], [1, 2, 3])["p"] == 1.0
    assert stats.paired([1, 2, 3], [1, 2, 3])["p_wilcoxon"] == 1.0
    assert stats.paired([2, 3, 4], [1, 2, 3])["p"] == 0.0  # the same gain on every seed
    assert stats.paired([1], [0])["p"] is None
    with pytest.raises(ValueError, match="one value per seed"):
        stats.paired([1, 2], [1])


def test_holm_known_answer():
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert stats.holm([None, 0.02, 0.5]) == [None, pytest.approx(0.04), pytest.approx(0.5)]
    assert stats.holm([0.6, 0.9]) == [1.0, 1.0]  # capped
    assert stats.holm([]) == []


def test_holm_turns_a_lone_significant_claim_in_ten_inconclusive():
    rows = [{"a_mean": 1.0, "b_mean": 0.0, "p": 0.02}] + [
        {"a_mean": 1.0, "b_mean": 0.0, "p": 0.5} for _ in range(9)]
    ruled = stats.rule_family(rows)
    assert ruled[0]["p_holm"] == pytest.approx(0.2)
    assert ruled[0]["verdict"] == "inconclusive"
    assert stats.rule_family(rows[:1])[0]["verdict"] == "reproduced"
    flipped = stats.rule_family([{"a_mean": 0.0, "b_mean": 1.0, "p": 0.001}])
    assert flipped[0]["verdict"] == "not reproduced"


def test_trend_known_answer():
    levels = [3, 4, 5, 6]
    slopes = [1.0, 2.0, 3.0]
    per_level = [[s * x + 7 * i for i, s in enumerate(slopes)] for x in levels]
    r = stats.trend(levels, per_level)
    assert r["slope"] == pytest.approx(2.0)
    assert r["p"] == pytest.approx(P_T2, rel=1e-9)
    flat = stats.trend(levels, [[1.0, 2.0, 3.0]] * 4)
    assert flat["slope"] == pytest.approx(0.0) and flat["p"] == 1.0


def test_trend_drops_a_seed_missing_a_level():
    r = stats.trend([1, 2], [[0.0, 0.0, None], [1.0, 2.0, 5.0]])
    assert r["n"] == 2 and r["slope"] == pytest.approx(1.5)


def test_censored_steps_count_failures_at_the_limit():
    success = [[True, False], [True, True]]
    steps = [[10, 99], [20, 30]]
    assert stats.censored_steps(success, steps, 100) == pytest.approx(40.0)
    # a controller that finds the source fast from the easy starts only, against one that
    # always finds it, slower: the mean over successes alone (10 vs 50) would rank them the
    # wrong way; with failures at the limit the first is the slower (55 vs 50)
    easy_only = stats.censored_steps([[True, False], [True, False]], [[10, 99], [10, 99]], 100)
    always = stats.censored_steps([[True, True], [True, True]], [[50, 50], [50, 50]], 100)
    assert easy_only == pytest.approx(55.0) and always == pytest.approx(50.0)


def test_survival_known_answer():
    f = stats.survival([True, False, True, True], [10, 20, 20, 5], 20, points=5)
    assert f["t"] == [0, 5, 10, 15, 20]
    assert f["f"] == [1.0, 0.75, 0.5, 0.5, 0.25]  # the failed agent never leaves f
    assert stats.survival([], [], 10, points=2)["f"] == [1.0, 1.0]
