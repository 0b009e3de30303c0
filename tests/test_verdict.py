"""Test of bench/verdict.py, REPRODUCTION.md's one verdict rule, on hand-made per-seed values whose Welch difference,
standard error and seed-pair shares are worked out below."""

import math
import os
import sys

import pytest

sys.dont_write_bytecode = True
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench"))
import verdict  # noqa: E402


def test_welch_difference_and_standard_error_by_hand():
    # a: mean 2, var 1 (ddof 1); b: mean 0, var 4: se = sqrt(1/3 + 4/3) = sqrt(5/3)
    w = verdict.welch([1, 2, 3], [-2, 0, 2])
    assert w["d"] == 2 and math.isclose(w["se"], math.sqrt(5 / 3))
    assert math.isclose(w["t"], 2 / math.sqrt(5 / 3))
    # Welch-Satterthwaite: (1/3 + 4/3)^2 / ((1/3)^2 / 2 + (4/3)^2 / 2) = (25/9) / (17/18) = 50/17
    assert math.isclose(w["df"], 50 / 17)
    assert verdict.welch([1, 2, 3], [5]) is None and verdict.welch([1, float("nan")], [1, 2]) is None


def test_greater_claim_each_verdict():
    # resolved in the paper's direction: d = 10, se = sqrt(1/3 + 1/3) = 0.82
    r = verdict.verdict([10, 11, 12], [0, 1, 2], "greater")
    assert r["verdict"] == verdict.HOLDS and r["resolved"] and r["pairs_with_sign"] == 1.0
    # the same numbers the other way round: resolved against the paper
    assert verdict.verdict([0, 1, 2], [10, 11, 12], "greater")["verdict"] == verdict.DOES_NOT_HOLD
    # d = 1 with se = sqrt(1/3 + 1/3) = 0.82: 1.2 s.e., the paper's sign but not resolved
    r = verdict.verdict([1, 2, 3], [0, 1, 2], "greater")
    assert r["verdict"] == verdict.CONSISTENT and not r["resolved"]
    # the opposite sign, unresolved: no difference detected
    assert verdict.verdict([0, 1, 2], [1, 2, 3], "greater")["verdict"] == verdict.NO_DIFFERENCE
    # equal means
    assert verdict.verdict([1, 2, 3], [2, 2, 2], "greater")["verdict"] == verdict.NO_DIFFERENCE


def test_majority_of_seed_pairs_is_required_beyond_two_standard_errors():
    # half of a's seeds far above b, half below it: d = 5.15 - 2.035 = 3.115 against se = 1.51 (2.06 s.e.), yet only
    # 32 of the 64 seed pairs have d's sign, so the difference is not resolved
    a, b = [1.0, 1.1, 1.2, 1.3, 9.0, 9.1, 9.2, 9.3], [2.0, 2.01, 2.02, 2.03, 2.04, 2.05, 2.06, 2.07]
    w = verdict.welch(a, b)
    assert math.isclose(w["d"], 3.115) and 2 * w["se"] < w["d"] < 2.1 * w["se"]
    r = verdict.verdict(a, b, "greater")
    assert r["pairs_with_sign"] == 0.5 and not r["resolved"] and r["verdict"] == verdict.CONSISTENT
    # one more seed of a above b: 40 of 72 pairs, and still beyond 2 s.e.: resolved
    r = verdict.verdict(a + [9.4], b, "greater")
    assert r["pairs_with_sign"] == 40 / 72 and r["resolved"] and r["verdict"] == verdict.HOLDS


def test_parity_claims_are_never_holds():
    assert verdict.verdict([1, 2, 3], [0, 1, 2], "parity")["verdict"] == verdict.NO_DIFFERENCE
    r = verdict.verdict([10, 11, 12], [0, 1, 2], "parity")
    assert r["verdict"] == verdict.DOES_NOT_HOLD and r["d"] > 0
    assert verdict.verdict([0, 1, 2], [10, 11, 12], "parity")["verdict"] == verdict.DOES_NOT_HOLD


def test_one_seed_arm_is_not_measured_and_a_bad_kind_is_refused():
    r = verdict.verdict([286.2], [361.5, 175.4, 284.6], "greater")
    assert r["verdict"] == verdict.NOT_MEASURED and "1 and 3" in verdict.fmt(r)
    with pytest.raises(ValueError, match="unknown claim kind 'less'"):
        verdict.verdict([1, 2], [1, 2], "less")


def test_fmt_gives_difference_standard_error_and_pairs():
    r = verdict.verdict([10, 11, 12], [0, 1, 2], "greater")
    assert verdict.fmt(r) == "d = 10.0 ± 0.8 (12.2 s.e., Welch df 4.0; 9/9 seed pairs with d's sign)"
