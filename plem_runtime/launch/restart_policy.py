"""The restart policy of a component, as supervisord's and dora's: ``never``, ``on-failure``
(a non-zero exit, a crash, a hang or a start that never got ready) or ``always``; at most
``max_restarts`` in ``window`` seconds, then ``failed``; exponential back-off from
``backoff_initial`` to ``backoff_max``.

A component that exits with ``ExitCode.CONFIG`` (78, sysexits' EX_CONFIG: a user error that a
restart cannot fix, plem_runtime.errors) is never restarted, whatever the mode: it fails at
once, its WHAT/WHY/HOW shown once, as systemd's ``RestartPreventExitStatus=78`` does for a
unit.

Each component's policy is data: :class:`RestartPolicy`'s defaults (the only place its
numbers are written; the README's are tested against them), its registry entry's
``restart=`` keys and a launch file's ``restart=`` overrides, resolved into the plan. Pure
logic: the supervisor applies it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from plem_runtime.errors import ConfigError, ExitCode

MODES = ("never", "on-failure", "always")


@dataclass(frozen=True)
class RestartPolicy:
    mode: str = "on-failure"  # never | on-failure | always
    max_restarts: int = 5  # within window
    window: float = 60.0  # s
    backoff_initial: float = 0.5  # s before the first restart
    backoff_max: float = 8.0  # s
    ready_timeout: float = 20.0  # s from start to the liveliness token
    stop_timeout: float = 5.0  # s after SIGINT before SIGTERM, and again before SIGKILL


#: The component whose stop is the arm's: the RT driver.
ARM = "rt_driver"
#: s the RT driver's stop timeout allows beyond its stop_time_bound: the loop's last cycle,
#: the brakes, releasing the segment and the exit.
ARM_STOP_MARGIN = 2.0
#: s beyond its stop_time_bound after which an RT driver whose stop hangs forces itself out,
#: the brakes first: within ARM_STOP_MARGIN, so that this comes before the supervisor's
#: SIGTERM and SIGKILL (a SIGKILL skips the brakes)
ARM_FORCED_EXIT = 1.0


def plan_policy(plan, name: str) -> RestartPolicy:
    """Component ``name``'s policy in ``plan`` (a LaunchPlan), as the supervisor and the
    systemd units use it: the registry's, with the launch file's overrides; for the RT
    driver (:data:`ARM`) a ``stop_timeout`` (SIGINT to SIGTERM) that never cuts its
    category-1 stop short, which takes up to its stop_time_bound (a slow arm's can exceed
    the default)."""
    from plem_runtime.rt.safety import stop_time_bound

    component = plan.components[name]
    policy = policy_from(RestartPolicy(), component.restart, name)
    if name == ARM:
        bound = stop_time_bound(plan.joints)
        policy = dataclasses.replace(policy, stop_timeout=max(policy.stop_timeout,
                                                              bound + ARM_STOP_MARGIN))
    return policy


def policy_from(base: RestartPolicy, overrides: Mapping[str, Any], component: str
                ) -> RestartPolicy:
    """``base`` with ``overrides``; a ConfigError names a bad key or value."""
    known = {f.name for f in dataclasses.fields(RestartPolicy)}
    for key in overrides:
        if key not in known:
            raise ConfigError(f"Unknown restart policy key '{key}' for {component}",
                              what=f"One of {', '.join(sorted(known))}", why=f"Got '{key}'",
                              how="Fix the launch file's restart= entry")
    mode = overrides.get("mode", base.mode)
    if mode not in MODES:
        raise ConfigError(f"Unknown restart mode '{mode}' for {component}",
                          what="never, on-failure or always", why=f"Got '{mode}'",
                          how="Fix the launch file's restart= entry")
    try:
        return dataclasses.replace(base, **{k: type(getattr(base, k))(v)
                                            for k, v in overrides.items()})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"Invalid restart policy for {component}", what="numbers for the "
                          "counts and times", why=str(exc), how="Fix the launch file") from None


def backoff_delay(policy: RestartPolicy, attempt: int) -> float:
    """The wait before restart number ``attempt`` (1-based): initial * 2^(attempt-1)."""
    return min(policy.backoff_max, policy.backoff_initial * (2 ** max(0, attempt - 1)))


def restart_wanted(policy: RestartPolicy, exit_code: int | None) -> bool:
    """Does ``policy`` restart a component that ended with ``exit_code`` (None: it hung, or
    never got ready; negative: killed by that signal)? Never after a configuration error."""
    if exit_code == ExitCode.CONFIG:
        return False
    if policy.mode == "always":
        return True
    return policy.mode == "on-failure" and exit_code != 0
