"""An audit's verdict in words, the same in every table, page and terminal line.

An audit that confirmed no caging claim (the family had none) only checked the
bounds against the truth: it says so ("no claim") rather than "pass".

>>> audit_verdict({"passed": True, "formations_checked": 0})
'no claim'
>>> audit_verdict({"passed": True, "formations_checked": 7}), audit_verdict({"passed": False})
('pass', 'FAIL')
"""

from __future__ import annotations

from typing import Any

__all__ = ["VERDICT_MEANINGS", "audit_verdict", "failure_summary"]

#: What each verdict means, for the pages that print it.
VERDICT_MEANINGS = {
    "pass": "every caging claim checked holds for the true shape, and the bounds hold it",
    "no claim": "no caging claim to check (the family has no caging set); the bounds hold "
                "the true shape",
    "FAIL": "a caging claim or a bound is broken by the true shape",
}


def audit_verdict(audit: dict[str, Any]) -> str:
    """"pass", "no claim" or "FAIL" for an ``AuditResult.to_dict()``."""
    if not audit["passed"]:
        return "FAIL"
    return "pass" if audit.get("formations_checked", 0) > 0 else "no claim"


def failure_summary(audit: dict[str, Any]) -> str:
    """One line on why an audit (``AuditResult.to_dict()``) failed, for tables and stderr."""
    text = f"SOUNDNESS AUDIT FAILED: {len(audit['failures'])} broken caging claim(s)"
    for name, c in audit["containment"].items():
        worst = max(c["inner_outside_truth"], c["truth_outside_outer"])
        if worst > audit["bounds_tolerance"] or c.get("inner_samples_outside_truth") or \
                c.get("truth_samples_outside_outer"):
            units = audit.get("units", "m²")
            text += (f"; {name} bounds miss the truth: P⁻ {c['inner_outside_truth']:.2g} "
                     f"{units} outside it, {c['truth_outside_outer']:.2g} {units} of it outside "
                     f"P⁺ (allowed {audit['bounds_tolerance']:.2g})")
    return text
