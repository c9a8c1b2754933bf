"""Trial-by-trial comparison of two evaluations of the same protocol.

Two ``modex_policies.evaluate`` runs with the same protocol, seeds and bank play identical trials
(the same start state, object, pose and env seed), so their difference is best read pair by
pair: per stage, how many trials only A wins and only B wins, the success difference B - A with
Newcombe's paired 95 % interval, and McNemar's exact test. A rate difference of two unpaired
240-trial rates would have a ~4-point std; the paired test looks only at the discordant trials.
"""

from __future__ import annotations

from pathlib import Path

from modex_policies.evaluation.results import TRIAL_KEY, read_episodes
from modex_policies.evaluation.stats import paired_counts, paired_difference


def read_outcomes(path: str | Path) -> dict[tuple[str, ...], dict[str, bool]]:
    """``{trial key: {"success", "os_respected"}}`` from an evaluation's ``episodes.csv`` (the
    file or its folder)."""
    rows = read_episodes(path, (*TRIAL_KEY, "success", "os_respected"))
    out = {}
    for r in rows:
        key = tuple(r[c] for c in TRIAL_KEY)
        if key in out:
            raise ValueError(f"{path} holds trial {dict(zip(TRIAL_KEY, key, strict=True))} twice")
        out[key] = {"success": r["success"] == "True", "os_respected": r["os_respected"] == "True"}
    return out


def compare(a: dict, b: dict) -> dict[str, dict]:
    """Per stage (``"1"``, ``"2"``, ...) and ``"all"``: :func:`paired_difference` of success
    (B - A) plus both rates and both OS-respected rates, in percent."""
    if a.keys() != b.keys():
        first = sorted(a.keys() ^ b.keys())[0]
        raise ValueError(
            f"the evaluations hold different trials (e.g. "
            f"{dict(zip(TRIAL_KEY, first, strict=True))} is in only one); compare runs of the "
            "same protocol, seeds and bank"
        )
    groups: dict[str, list] = {"all": sorted(a)}
    for key in sorted(a):
        groups.setdefault(key[TRIAL_KEY.index("stage")], []).append(key)
    out = {}
    for name in sorted(groups, key=lambda g: (g == "all", g)):
        keys = groups[name]
        n = len(keys)
        sa, sb = [a[k]["success"] for k in keys], [b[k]["success"] for k in keys]
        st = paired_difference(*paired_counts(sa, sb))
        st.update(
            rate_a=100 * sum(sa) / n,
            rate_b=100 * sum(sb) / n,
            os_a=100 * sum(a[k]["os_respected"] for k in keys) / n,
            os_b=100 * sum(b[k]["os_respected"] for k in keys) / n,
        )
        out[name] = st
    return out


def markdown(stats: dict[str, dict], name_a: str, name_b: str) -> str:
    lines = [
        f"| stage | trials | {name_a} % | {name_b} % | only {name_a} | only {name_b} | "
        f"{name_b} - {name_a} (95 % paired) | McNemar p | OS respected % ({name_a} / {name_b}) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, st in stats.items():
        lo, hi = st["newcombe"]
        lines.append(
            f"| {name} | {st['n']} | {st['rate_a']:.2f} | {st['rate_b']:.2f} | "
            f"{st['only_a']} | {st['only_b']} | {100 * st['diff']:+.2f} "
            f"[{100 * lo:+.1f}, {100 * hi:+.1f}] | {st['p_mcnemar']:.3g} | "
            f"{st['os_a']:.1f} / {st['os_b']:.1f} |"
        )
    return "\n".join(lines) + "\n"
