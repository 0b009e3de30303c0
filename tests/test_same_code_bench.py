"""bench/same_code.py's comparison: every value of every non-timing tag at every step, exactly."""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "bench"))
import same_code  # noqa: E402


def test_compare_finds_every_kind_of_difference():
    old = {"losses/qf1_loss": [(1, 0.5), (2, 0.25)], "charts/SPS": [(1, 30.0)], "eval/episodic_return": [(2, -3.0)]}
    assert same_code.compare(old, {**old, "charts/SPS": [(1, 31.0)]}) == (2, 3, [])  # timing tags left out
    tags, values, diffs = same_code.compare(old, {**old, "losses/qf1_loss": [(1, 0.5), (2, 0.25000003)]})
    assert (tags, values) == (2, 3) and diffs == [("losses/qf1_loss", "step 2: 0.25 against 0.25000003")]
    _, _, diffs = same_code.compare(old, {**old, "eval/episodic_return": [(3, -3.0)]})
    assert [t for t, _ in diffs] == ["eval/episodic_return"] and diffs[0][1].startswith("steps differ")
    _, _, diffs = same_code.compare(old, {**old, "losses/actor_loss": [(2, 1.0)]})
    assert diffs == [("losses/actor_loss", "logged only by this checkout")]
