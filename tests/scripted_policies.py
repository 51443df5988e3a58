"""Scripted policies for ``plem eval``'s tests and benchmark (tests/test_eval.py,
tests/benchmarks/bench_eval.py): a pusher that moves the default robot's tool through the
table_cube scene's cube, and a policy that asks for too much. Both answer over Zenoh
(``remote_zenoh``) from the test's own process."""

from __future__ import annotations

import mujoco
import numpy as np

from plem_runtime.bus import messages as m

DT = 1 / 30
JOINTS = [f"joint{i}" for i in range(6)]
#: m: the tool's path through the cube (tcp, pointing down as at the start): above and
#: behind the cube (0.50, -0.20, 0.47; 4 cm), down beside it, then 24 cm along +x, which
#: pushes the cube past x = 0.60 (the scene's success region)
Y, Z = -0.2025, 0.47
ABOVE = [(0.42, Y, 0.53), (0.42, Y, Z)]
PUSH = [(0.42 + 0.02 * k, Y, Z) for k in range(1, 13)]
#: rad/s along the path (the joints' limits are 2.6 rad/s): slow enough to start from rest
#: again within the acceleration limit after a starved stream
SPEED = 0.2


def ik(model_path: str, initial: list[float], points) -> list[np.ndarray]:
    """Joint positions putting the tcp at each point with the start's orientation (damped
    least squares on MuJoCo's Jacobian of the launch's own sim_model.xml)."""
    model = mujoco.MjModel.from_xml_path(model_path)
    data = mujoco.MjData(model)
    qa = [int(model.joint(n).qposadr[0]) for n in JOINTS]
    da = [int(model.joint(n).dofadr[0]) for n in JOINTS]
    tcp = model.body("tcp").id

    def fk(q):
        data.qpos[qa] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return data.xpos[tcp].copy(), data.xmat[tcp].reshape(3, 3).copy()
    _, r0 = fk(np.array(initial))
    out, q = [], np.array(initial, float)
    for target in points:
        for _ in range(100):
            p, r = fk(q)
            err = np.concatenate([np.asarray(target) - p,
                                  0.5 * sum(np.cross(r[:, i], r0[:, i]) for i in range(3))])
            if np.linalg.norm(err) < 1e-8:
                break
            jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacBody(model, data, jp, jr, tcp)
            jac = np.vstack([jp[:, da], jr[:, da]])
            q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
        out.append(q.copy())
    return out


def timed(segments: list[list[np.ndarray]], step: float = 0.01):
    """The segments' joint paths, each with a quintic time scaling from rest to rest at about
    :data:`SPEED`: (times, rows)."""
    times, rows, t = [0.0], [np.asarray(segments[0][0], float)], 0.0
    for seg in segments:
        seg = np.asarray(seg, float)
        d = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
        n = int(max(d[-1] / SPEED * 1.875, 0.5) / step)
        for k in range(1, n + 1):
            x = k / n
            s = (10 * x**3 - 15 * x**4 + 6 * x**5) * d[-1]
            rows.append(np.array([np.interp(s, d, seg[:, j]) for j in range(seg.shape[1])]))
            times.append(t + k * step)
        t += n * step
    return np.array(times), np.array(rows)


class Pusher:
    """A scripted policy: the timed path from the start pose through the cube. Its clock
    runs with the wall clock but never more than :data:`LEAD` s ahead of where the arm is
    seen on the path (a starved stream or a busy machine does not let it run away from the
    arm), and starts again when the arm is back at the start pose (the next episode)."""

    LEAD = 0.3

    def __init__(self, model_path: str, initial: list[float]) -> None:
        above = ik(model_path, initial, ABOVE)
        push = ik(model_path, list(above[-1]), PUSH)
        self.initial = np.array(initial, float)
        self.times, self.rows = timed([[self.initial, *above], [above[-1], *push]])
        self.tau, self.last = 0.0, None
        self.episodes = 0

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        q = np.array(obs.positions)
        if self.last is None or (np.max(np.abs(q - self.initial)) < 1e-3 and self.tau > 1.0):
            self.tau, self.last = 0.0, obs.stamp  # a new episode
            self.episodes += 1
        self.tau += max(obs.stamp - self.last, 0.0)
        self.last = obs.stamp
        window = (self.times >= self.tau - 1.0) & (self.times <= self.tau)
        near = self.times[window][np.argmin(np.linalg.norm(self.rows[window] - q, axis=1))]
        self.tau = min(self.tau, near + self.LEAD)
        ts = self.tau + DT * np.arange(1, 11)
        acts = [[float(np.interp(t, self.times, self.rows[:, j])) for j in range(6)]
                for t in ts]
        return m.ActionChunk(joint_names=list(JOINTS), positions=acts, dt=DT,
                             observation_stamp=obs.stamp)


def greedy():
    """A policy that asks for too much, one way a call in turn: joint1 a whole radian in one
    action (far beyond its velocity limit), then joint0 past its position limit."""
    calls = {"n": 0}

    def infer(obs: m.Observation) -> m.ActionChunk:
        calls["n"] += 1
        here = list(obs.positions)
        rows = [list(here) for _ in range(10)]
        for r in rows[1:] if calls["n"] % 2 else rows:
            if calls["n"] % 2:
                r[1] = here[1] - 1.0
            else:
                r[0] = 4.0
        return m.ActionChunk(joint_names=list(obs.joint_names), positions=rows, dt=DT,
                             observation_stamp=obs.stamp)
    return infer
