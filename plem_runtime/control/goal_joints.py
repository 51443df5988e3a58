"""A goal's joint list, checked the same way by every door to the controller: the
controller itself (its Zenoh keys, so the bridge too) and the Python client, before sending.
Light to import (the client uses it)."""

from __future__ import annotations


def ambiguous_joints(names) -> str | None:
    """Why a goal's joint list says nothing or says it twice: no joints (it would preempt
    the running goal to move nothing), or one joint named more than once (which value
    wins?). None when it is fine."""
    if not names:
        return "the goal names no joints: there is nothing to move (give joint_names and " \
               "one position per joint)"
    seen, twice = set(), []
    for n in names:
        if n in seen and n not in twice:
            twice.append(n)
        seen.add(n)
    if twice:
        return f"the goal names joint(s) {', '.join(map(str, twice))} more than once: " \
               "each joint once, with one position"
    return None
