"""The IK solver as it was before its budget became iterations, for bench_planner's
baseline in the same run: a wall-time budget (``kinematics_solver_timeout``, 0.05 s),
numpy's ``linalg.solve`` for the damped step."""

from __future__ import annotations

import math
import time

import numpy as np

from plem_runtime.motion.kinematics import (ORIENTATION_TOLERANCE, POSITION_TOLERANCE,
                                            rotation_error_floats)


class OldNumericalIK:
    """The solver before the iteration budget (commit 784a17c), unchanged: its budget is
    the wall-time timeout, its restarts from the caller's generator."""

    #: The largest joint move of one iteration, rad (or m).
    STEP = 1.0

    def __init__(self, chain: Chain, params: GroupKinematics) -> None:
        self.chain = chain
        self.params = params

    def _converge(self, target: np.ndarray, q: np.ndarray, orientation: bool,
                  deadline: float, stop=None) -> np.ndarray | None:
        """Damped least squares from ``q``: the solution, or None (stagnating, 100
        iterations, past the deadline, or ``stop`` set). Plain floats but for the damped
        solve, and the chain's own written FK (:func:`chain_source`): numpy's per-call cost
        dominated 6-element maths (40 us an iteration, 24 of them FK; now about 20, 6 of
        them FK). An iteration moves no joint more than STEP (0.5 took a median 1.7 ms a
        solve on the built-in robots, 1.0 took 1.1 ms, at the same success rate)."""
        chain = self.chain
        rows_of = chain.fk_jacobian_rows
        lower, upper, wrap = self._limits()
        tx, ty, tz = float(target[0, 3]), float(target[1, 3]), float(target[2, 3])
        trot = tuple(float(x) for x in target[:3, :3].reshape(-1))
        n = 6 if orientation else 3
        diagonal = slice(None, None, n + 1)
        qs = [float(x) for x in q]
        dof = len(qs)
        lam = 0.05
        last = math.inf
        for it in range(100):
            pose, jrows = rows_of(qs)
            ex, ey, ez = tx - pose[9], ty - pose[10], tz - pose[11]
            ep = math.sqrt(ex * ex + ey * ey + ez * ez)
            if orientation:
                wx, wy, wz = rotation_error_floats(trot, pose[:9])
                eo = math.sqrt(wx * wx + wy * wy + wz * wz)
                e = (ex, ey, ez, wx, wy, wz)
            else:
                eo = 0.0
                e = (ex, ey, ez)
            if ep < POSITION_TOLERANCE and eo < ORIENTATION_TOLERANCE:
                return np.array(qs)
            err = ep + 0.2 * eo
            if it == 30 and err > 0.02:
                return None  # stagnating far from the goal: a fresh start is cheaper
            lam = max(1e-4, lam * 0.5) if err < last else min(1.0, lam * 4)
            last = min(err, last)
            j = np.array(jrows[:n])
            a = j @ j.T
            a.flat[diagonal] += lam * lam
            dq = (j.T @ np.linalg.solve(a, e)).tolist()
            step = max(map(abs, dq))
            scale = self.STEP / step if step > self.STEP else 1.0
            for i in range(dof):
                v = qs[i] + dq[i] * scale
                if wrap[i]:
                    qs[i] = (v + math.pi) % (2 * math.pi) - math.pi
                else:
                    qs[i] = lower[i] if v < lower[i] else upper[i] if v > upper[i] else v
            if time.perf_counter() > deadline or (stop is not None and stop.is_set()):
                return None
        return None

    def _limits(self) -> tuple[list, list, list]:
        """The chain's limits as floats (clamp's, for the hot path)."""
        cached = getattr(self, "_limits_cache", None)
        if cached is None or cached[0] is not self.chain:
            chain = self.chain
            lower = [float(x) for x in np.broadcast_to(chain.lower, (chain.dof,))]
            upper = [float(x) for x in np.broadcast_to(chain.upper, (chain.dof,))]
            wrap = [bool(x) for x in np.broadcast_to(chain.continuous, (chain.dof,))]
            cached = self._limits_cache = (chain, lower, upper, wrap)
        return cached[1], cached[2], cached[3]

    def solve(self, target: np.ndarray, seed: np.ndarray, *, orientation: bool = True,
              timeout: float | None = None, rng: np.random.Generator | None = None,
              accept=None, restarts: int | None = None, stop=None) -> np.ndarray | None:
        """Joint positions reaching ``target`` (4x4, base frame), or None.

        Starts from the seed, then from random positions inside the limits, until
        ``timeout`` (kinematics_solver_timeout) has passed; the first solution that
        ``accept(q)`` takes (a collision check) is returned. A solution reached from the
        seed is the one nearest the seed there is. ``restarts`` bounds the random restarts
        by count, for a result that does not depend on how busy the machine is (pass
        ``timeout=math.inf`` with it). ``stop`` (a threading.Event) abandons the search
        within one iteration when set: a stopping planner never waits for a timeout."""
        timeout = self.params.kinematics_solver_timeout if timeout is None else timeout
        rng = rng or np.random.default_rng()
        deadline = time.perf_counter() + timeout
        start = self.chain.clamp(np.asarray(seed, dtype=float))
        tries = 0
        while time.perf_counter() < deadline:
            if (restarts is not None and tries > restarts) or \
                    (stop is not None and stop.is_set()):
                break
            tries += 1
            q = self._converge(target, start.copy(), orientation, deadline, stop)
            if q is not None and (accept is None or accept(q)):
                return q
            start = self.chain.random(rng)
        return None
