"""Success panels: rates with 95 % Wilson score intervals."""

import math

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), as fractions."""
    if trials <= 0:
        raise ValueError("a success rate needs at least one trial")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes={successes} must lie in [0, trials={trials}]")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = p + z * z / (2 * trials)
    margin = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return max(0.0, (centre - margin) / denominator), min(1.0, (centre + margin) / denominator)


def success_summary(successes: int, trials: int) -> dict:
    """Rate and 95 % Wilson interval, in percent, ready for a results JSON or a table cell."""
    low, high = wilson_interval(successes, trials)
    return {
        "successes": successes,
        "trials": trials,
        "rate": 100.0 * successes / trials,
        "ci95": [100.0 * low, 100.0 * high],
    }


def subgoal_summary(per_episode: list[dict]) -> dict:
    """Panel totals of the episodes' `subgoals`: {name: count reached} for the boolean parts and
    {name: {"median", "mean"}} for the measures (distances, coverage). Episodes without the field
    (older panels) are left out; an empty dict when none has it."""
    rows = [e["subgoals"] for e in per_episode if e.get("subgoals")]
    if not rows:
        return {}
    names = sorted(set().union(*rows))
    out: dict = {"episodes": len(rows)}
    for name in names:
        values = [row[name] for row in rows if name in row]
        if all(isinstance(v, bool) for v in values):
            out[name] = sum(values)
        else:
            ordered = sorted(float(v) for v in values)
            mid = len(ordered) // 2
            median = ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])
            out[name] = {"median": median, "mean": sum(ordered) / len(ordered)}
    return out


def success_by_cap(per_episode: list[dict], caps: list[int]) -> dict:
    """Success of a panel run at a long cap, re-read at shorter caps: an episode ends on the step it
    succeeds (alter.envs), so it succeeds under cap C exactly when it succeeded within C steps.
    {cap: success_summary}; a cap above the panel's own cap is refused (its failures might succeed)."""
    out = {}
    for cap in caps:
        successes = sum(bool(e["success"]) and int(e["length"]) <= cap for e in per_episode)
        out[int(cap)] = success_summary(successes, len(per_episode))
    return out
