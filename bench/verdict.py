"""REPRODUCTION.md's one verdict rule, computed from per-seed values (bench/paper.py applies it to every claim).

A claim compares arm A with arm B on one measure, one value per seed (a run's final return, its best return after
learning starts, its median gradient norm, ...). The paper says either that A is higher ("greater") or that A and B
perform alike ("parity"; lower-is-better measures are written with A and B swapped).

    d  = mean(A) - mean(B)
    se = sqrt(var(A) / n_A + var(B) / n_B)      Welch's standard error, sample variances (ddof 1)

The difference is *resolved* when |d| > 2 se and d has the same sign in more than half of the seed pairs (each seed
of A against each seed of B), so that one seed cannot carry it. Then:

    greater:  holds                                 resolved, d > 0
              does not hold                         resolved, d < 0
              direction consistent, not resolved    not resolved, d > 0
              no difference detected                not resolved, d <= 0
    parity:   no difference detected                not resolved (what parity predicts, at this number of seeds)
              does not hold                         resolved (A is higher, or lower: the row says which)
    either:   not measured                          an arm has fewer than 2 seeds: no standard error

Why 2 se: with 3 seeds an arm, Welch's t has 2 to 4 degrees of freedom, where p < 0.05 two-sided needs t above 2.8
to 4.3; 2 se is therefore not a significance test but a screen that the difference exceeds the seeds' spread, and
every row gives d, se, t and the degrees of freedom so that a reader can apply a stricter one. Parity is never
"holds": 3 seeds cannot show two arms equal, only fail to tell them apart.
"""

import math

KINDS = ("greater", "parity")
HOLDS, DOES_NOT_HOLD = "holds", "does not hold"
CONSISTENT, NO_DIFFERENCE, NOT_MEASURED = "direction consistent, not resolved", "no difference detected", "not measured"


def clean(values):
    return [float(v) for v in values if v is not None and not math.isnan(float(v))]


def welch(a, b):
    """d = mean(a) - mean(b), its Welch standard error, t = d / se and the Welch-Satterthwaite degrees of freedom;
    None where either has fewer than 2 values."""
    a, b = clean(a), clean(b)
    if len(a) < 2 or len(b) < 2:
        return None
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    va = sum((x - ma) ** 2 for x in a) / (len(a) - 1) / len(a)  # var / n
    vb = sum((x - mb) ** 2 for x in b) / (len(b) - 1) / len(b)
    se = math.sqrt(va + vb)
    d = ma - mb
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if va + vb > 0 else math.inf
    t = d / se if se > 0 else (math.inf if d > 0 else -math.inf if d < 0 else 0.0)
    return {"d": d, "se": se, "t": t, "df": df, "n_a": len(a), "n_b": len(b)}


def pairs_with_sign(a, b, sign):
    """The share of seed pairs (each value of a against each of b) whose difference has the given sign (+1, -1)."""
    a, b = clean(a), clean(b)
    pairs = [(x - y) * sign > 0 for x in a for y in b]
    return sum(pairs) / len(pairs) if pairs else 0.0


def verdict(a, b, kind):
    """The rule above for per-seed values a (arm A) and b (arm B): a dict with the verdict, d, se, t, df, the share of
    seed pairs with d's sign and whether the difference is resolved."""
    if kind not in KINDS:
        raise ValueError(f"unknown claim kind {kind!r}: use one of {', '.join(KINDS)}")
    w = welch(a, b)
    if w is None:
        return {"verdict": NOT_MEASURED, "resolved": False, "n_a": len(clean(a)), "n_b": len(clean(b))}
    sign = 1 if w["d"] > 0 else -1 if w["d"] < 0 else 0
    share = pairs_with_sign(a, b, sign) if sign else 0.0
    resolved = sign != 0 and abs(w["d"]) > 2 * w["se"] and share > 0.5
    if kind == "greater":
        v = (HOLDS if sign > 0 else DOES_NOT_HOLD) if resolved else (CONSISTENT if sign > 0 else NO_DIFFERENCE)
    else:
        v = DOES_NOT_HOLD if resolved else NO_DIFFERENCE
    return {"verdict": v, "resolved": resolved, "pairs_with_sign": share, **w}


def fmt(r, digits=1):
    """A verdict's numbers in one phrase: "d = 1476.0 ± 256.0 (5.8 s.e., Welch df 3.1; 9/9 seed pairs)"."""
    if r["verdict"] == NOT_MEASURED:
        return f"not measured (seeds: {r['n_a']} and {r['n_b']}; 2 each are needed)"
    pairs = round(r["pairs_with_sign"] * r["n_a"] * r["n_b"])
    return (
        f"d = {r['d']:.{digits}f} ± {r['se']:.{digits}f} ({abs(r['t']):.1f} s.e., Welch df {r['df']:.1f}; "
        f"{pairs}/{r['n_a'] * r['n_b']} seed pairs with d's sign)"
    )
