"""Sibling agent files stay parallel: `diff td3_gpt.py td3_gpt_pomdp.py` shows only what is POMDP-specific."""
import difflib
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def changed_lines(a, b):
    with open(os.path.join(ROOT, a)) as f:
        left = f.read().splitlines()
    with open(os.path.join(ROOT, b)) as f:
        right = f.read().splitlines()
    diff = difflib.unified_diff(left, right, lineterm="", n=0)
    return [line for line in diff if line[:1] in "+-" and not line.startswith(("+++", "---"))]


def test_pomdp_agent_differs_only_in_its_defaults_and_docstring():
    lines = changed_lines("td3_gpt.py", "td3_gpt_pomdp.py")
    added = [line[1:] for line in lines if line.startswith("+")]
    removed = [line[1:] for line in lines if line.startswith("-")]
    assert removed == [
        "# TD3 with a GPT backbone for online continuous control, in one file (CleanRL style).",
        "\"\"\"TD3-GPT: CleanRL's TD3 (td3_continuous_action.py) with a small GPT over a context window.",
        '    env_id: str = "HalfCheetah-v4"',
        '    """the id of the environment (gymnasium MuJoCo, or a MuJoCo-POMDP id such as HalfCheetah-P-v4)"""',
        '    conditioning: Literal["obs_only", "interleaved", "embed_concat", "cross_attn"] = "obs_only"',
    ]
    assert '    env_id: str = "HalfCheetah-P-v4"' in added
    assert '    conditioning: Literal["obs_only", "interleaved", "embed_concat", "cross_attn"] = "embed_concat"' in added
    assert len(added) == 8
