#!/usr/bin/env python3
"""MuJoCo peer of cwyc's rapier tool-use arena, for the env-step benchmark.

The scene is bench/mujoco_arena.xml (its header says how each rapier parameter maps to
MuJoCo). One env step mirrors `Arena::step` in crates/cwyc-env/src/arena.rs:

    ctrl = action (MuJoCo clamps to ctrlrange [-1, 1]);
    mj_step(model, data, nstep=5)            # 5 x 0.01 s = one 0.05 s env step
    random box: qvel += +-0.01 per axis      # random sign per axis per env step
    possession: gap test (touch distance 0.05) -> activate a weld, switch the held object's
                collision class, unlock the heavy/unreliable box
    observation (16 float32): agent xy, 4 objects xy, agent vxy, 4 held flags

Policy: a uniform [-1, 1]^2 action held for 10 env steps; reset (mj_resetData + random
arrangement, unreliable draw, goals) every 1600 env steps, as an episode of cwyc.

    python bench/mujoco_env.py --steps 20000 --envs 1 --workers 1 --integrator rk4 --json
    python bench/mujoco_env.py --steps 20000 --envs 5 --workers 2 --integrator euler --json
    python bench/mujoco_env.py --check          # physics sanity checks, no timing

`--steps` is env steps per env. With several envs the envs are split over the workers
(5 on 2 -> 3 + 2), each worker steps its envs round-robin, and the aggregate is
total env steps / (last worker end - first worker start), both clocks CLOCK_MONOTONIC.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time

import mujoco
import numpy as np

XML_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "mujoco_arena.xml")

FRAME_SKIP = 5  # mj_steps (0.01 s) per env step
EPISODE_LEN = 1600
ACTION_HOLD = 10
KICK = 0.01  # random-box velocity kick per axis per env step (m/s)
TOUCH = 0.05  # physics.touch_distance: a gap <= this picks an object up
AGENT_RADIUS = 0.5
HALF = 0.6  # object half size
START_HALF_EXTENT = 1.0
RING = (3.5, 8.0, 2.0)  # spawn and goal ring: min radius, max radius, min separation
N_GOALS = 5  # locomotion + one per object

OBJECTS = ("tool", "heavy", "unreliable", "random")
TOOL, HEAVY, UNRELIABLE, RANDOM = range(4)
P_RESPONSIVE = 0.5

INTEGRATORS = {
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}

# Collision classes (see mujoco_arena.xml): a held object becomes class "held".
OBJECT_CLASS = (4, 15)
HELD_CLASS = (8, 5)


def ball_box_gap(px, py, r, cx, cy, h):
    dx = max(abs(px - cx) - h, 0.0)
    dy = max(abs(py - cy) - h, 0.0)
    return math.sqrt(dx * dx + dy * dy) - r


def box_box_gap(x1, y1, h1, x2, y2, h2):
    return max(abs(x1 - x2) - h1 - h2, abs(y1 - y2) - h1 - h2)


class ArenaEnv:
    """One arena with its own MjModel (reset writes body_pos and geom classes into it)."""

    def __init__(self, integrator="rk4", seed=0, xml_path=XML_PATH):
        m = mujoco.MjModel.from_xml_path(xml_path)
        m.opt.integrator = INTEGRATORS[integrator]
        self.model = m
        self.data = mujoco.MjData(m)
        self.rng = np.random.default_rng(seed)
        d = self.data
        # Cached views into mjData / mjModel memory (valid for the object's life).
        self.qpos = d.qpos
        self.qvel = d.qvel
        self.ctrl = d.ctrl
        self.eq_active = d.eq_active
        self.body_ids = [m.body(n).id for n in OBJECTS]
        self.geom_ids = [m.geom(n).id for n in OBJECTS]
        self.hold_eq = {TOOL: m.equality("hold_tool").id,
                        HEAVY: m.equality("hold_heavy").id,
                        UNRELIABLE: m.equality("hold_unreliable").id}
        self.lock_eq = {HEAVY: (m.equality("lock_heavy_x").id, m.equality("lock_heavy_y").id),
                        UNRELIABLE: (m.equality("lock_unreliable_x").id,
                                     m.equality("lock_unreliable_y").id)}
        # qpos/qvel layout: agent x,y then each object x,y (joint order of the XML).
        assert m.nq == 10 and m.nv == 10
        self.obs = np.zeros(16, dtype=np.float32)
        self.anchor = np.zeros(8)  # spawn points (= body_pos), flat
        self.held = [False] * 4
        self.responsive = [True] * 4
        self.goals = np.zeros((N_GOALS, 2))
        self.kicks = np.zeros((EPISODE_LEN, 2))
        self.t = 0
        self.reset()

    # -- reset ---------------------------------------------------------------------------
    def _ring(self, ok):
        rng = self.rng
        lo, hi, _ = RING
        for _ in range(10_000):
            r = rng.uniform(lo, hi)
            phi = rng.uniform(0.0, 2.0 * math.pi)
            p = (r * math.cos(phi), r * math.sin(phi))
            if ok(p):
                return p
        raise RuntimeError("spawn sampling failed")

    def reset(self):
        m, d, rng = self.model, self.data, self.rng
        mujoco.mj_resetData(m, d)
        sep2 = RING[2] ** 2
        placed = []
        for i in range(4):
            p = self._ring(lambda q: all((q[0] - a) ** 2 + (q[1] - b) ** 2 >= sep2
                                         for a, b in placed))
            placed.append(p)
            m.body_pos[self.body_ids[i]] = (p[0], p[1], 0.0)
            self.anchor[2 * i] = p[0]
            self.anchor[2 * i + 1] = p[1]
            m.geom_contype[self.geom_ids[i]], m.geom_conaffinity[self.geom_ids[i]] = (
                (16, 1) if i == RANDOM else OBJECT_CLASS)
        taken = []
        for g in range(N_GOALS):
            p = self._ring(lambda q: all((q[0] - a) ** 2 + (q[1] - b) ** 2 >= sep2
                                         for a, b in placed + taken))
            taken.append(p)
            self.goals[g] = p
        s = START_HALF_EXTENT
        self.qpos[0] = rng.uniform(-s, s)
        self.qpos[1] = rng.uniform(-s, s)
        self.responsive = [True, True, bool(rng.random() < P_RESPONSIVE), True]
        self.held = [False] * 4
        for e in self.hold_eq.values():
            self.eq_active[e] = 0
        for e in self.lock_eq[HEAVY]:
            self.eq_active[e] = 1
        for e in self.lock_eq[UNRELIABLE]:
            self.eq_active[e] = 0 if self.responsive[UNRELIABLE] else 1
        # One episode of random-walk kick signs, drawn up front (one numpy call per episode).
        self.kicks = np.where(rng.random((EPISODE_LEN, 2)) < 0.5, KICK, -KICK)
        self.t = 0
        self._write_obs()
        return self.obs

    # -- step ----------------------------------------------------------------------------
    def step(self, action):
        qpos, qvel = self.qpos, self.qvel
        self.ctrl[:] = action
        mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        k = self.kicks[self.t]
        qvel[8] += k[0]
        qvel[9] += k[1]
        self._possession()
        self.t += 1
        self._write_obs()
        return self.obs

    def _possession(self):
        held, qpos, anchor = self.held, self.qpos, self.anchor
        ax, ay = float(qpos[0]), float(qpos[1])
        for i in (TOOL, HEAVY, UNRELIABLE):  # static/random objects never attach
            if held[i] or not self.responsive[i]:
                continue
            if i == HEAVY and not held[TOOL]:  # heavy needs the tool
                continue
            ox = anchor[2 * i] + qpos[2 + 2 * i]
            oy = anchor[2 * i + 1] + qpos[3 + 2 * i]
            touching = ball_box_gap(ax, ay, AGENT_RADIUS, ox, oy, HALF) <= TOUCH
            if not touching and i == HEAVY:
                for j in (TOOL, UNRELIABLE):
                    if held[j] and box_box_gap(anchor[2 * j] + qpos[2 + 2 * j],
                                               anchor[2 * j + 1] + qpos[3 + 2 * j], HALF,
                                               ox, oy, HALF) <= TOUCH:
                        touching = True
                        break
            if touching:
                self._attach(i, ax, ay, ox, oy)

    def _attach(self, i, ax, ay, ox, oy):
        m = self.model
        if i in self.lock_eq:
            for e in self.lock_eq[i]:
                self.eq_active[e] = 0
        # start the object at the agent's velocity (as the rapier arena does)
        self.qvel[2 + 2 * i] = self.qvel[0]
        self.qvel[3 + 2 * i] = self.qvel[1]
        g = self.geom_ids[i]
        m.geom_contype[g], m.geom_conaffinity[g] = HELD_CLASS
        e = self.hold_eq[i]
        m.eq_data[e, 3:6] = (ox - ax, oy - ay, 0.0)  # pose of body2 (object) in body1 (agent)
        m.eq_data[e, 6:10] = (1.0, 0.0, 0.0, 0.0)
        self.eq_active[e] = 1
        self.held[i] = True

    def _write_obs(self):
        obs, qpos = self.obs, self.qpos
        obs[0:2] = qpos[0:2]
        obs[2:10] = self.anchor + qpos[2:10]
        obs[10:12] = self.qvel[0:2]
        obs[12:16] = self.held


def run_envs(envs, steps, seed):
    """Steps `envs` round-robin for `steps` env steps each with the held random policy."""
    rng = np.random.default_rng(seed + 1_000_003)
    n = len(envs)
    actions = [np.zeros(2) for _ in range(n)]
    for t in range(steps):
        if t % ACTION_HOLD == 0:
            block = rng.uniform(-1.0, 1.0, (n, 2))
            for i in range(n):
                actions[i] = block[i]
        for i in range(n):
            env = envs[i]
            if env.t >= EPISODE_LEN:
                env.reset()
            env.step(actions[i])


def _worker(args):
    n_envs, steps, integrator, seed, warmup, barrier, pin = args
    if pin is not None:
        try:
            os.sched_setaffinity(0, {pin})
        except (AttributeError, OSError):
            pass
    envs = [ArenaEnv(integrator, seed=seed + i) for i in range(n_envs)]
    run_envs(envs, warmup, seed)
    if barrier is not None:
        barrier.wait()
    t0 = time.perf_counter()
    run_envs(envs, steps, seed + 17)
    t1 = time.perf_counter()
    return n_envs * steps, t0, t1


def bench(steps, n_envs, workers, integrator, warmup, pin):
    if workers <= 1:
        done, t0, t1 = _worker((n_envs, steps, integrator, 0, warmup, None,
                                0 if pin else None))
        return done, t1 - t0
    split = [n_envs // workers + (1 if w < n_envs % workers else 0) for w in range(workers)]
    split = [s for s in split if s > 0]
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    with ctx.Manager() as manager:
        barrier = manager.Barrier(len(split))
        ncpu = os.cpu_count() or 1
        jobs = [(s, steps, integrator, 1000 * w, warmup, barrier,
                 (w % ncpu) if pin else None) for w, s in enumerate(split)]
        with ctx.Pool(len(split)) as pool:
            res = pool.map(_worker, jobs)
    done = sum(r[0] for r in res)
    return done, max(r[2] for r in res) - min(r[1] for r in res)


# -- sanity checks (--check) -------------------------------------------------------------
def check():
    """Prints physics checks against the rapier arena's analytic behaviour."""
    out = {}
    m_agent, b, fl = 2.618, 0.05 * 2.618, 0.01 * 2.618 * 9.81
    for integ in ("rk4", "euler"):
        env = ArenaEnv(integ, seed=3)
        # park every object far away from the agent's path
        for i, (x, y) in enumerate([(-8, -8), (-8, 8), (8, -8), (8, 8)]):
            env.model.body_pos[env.body_ids[i]] = (x, y, 0)
            env.anchor[2 * i:2 * i + 2] = (x, y)
        env.qpos[:] = 0
        env.qvel[:] = 0
        for _ in range(100):  # 5 s at 1 N along +x
            env.step((1.0, 0.0))
        c = b / m_agent
        vt = (1.0 - fl) / b
        v_exact = vt * (1 - math.exp(-c * 5.0))
        x_exact = vt * (5.0 - (1 - math.exp(-c * 5.0)) / c)
        out[f"{integ}_free_flight_5s"] = {
            "x": round(float(env.qpos[0]), 5), "x_analytic": round(x_exact, 5),
            "vx": round(float(env.qvel[0]), 5), "vx_analytic": round(v_exact, 5)}
        # static friction: 0.2 N < mu m g = 0.2568 N must not move a body at rest
        env.qpos[:2] = 0
        env.qvel[:] = 0
        for _ in range(100):
            env.step((0.2, 0.0))
        out[f"{integ}_static_friction_x_after_5s_at_0.2N"] = float(env.qpos[0])
    # pushing the locked heavy box: it must not move; then pick tool and heavy up
    env = ArenaEnv("rk4", seed=5)
    for i, (x, y) in enumerate([(3, 0), (-4, 0), (0, 6), (0, -7)]):
        env.model.body_pos[env.body_ids[i]] = (x, y, 0)
        env.anchor[2 * i:2 * i + 2] = (x, y)
    env.qpos[:] = 0
    env.qvel[:] = 0
    env.t = 0
    for _ in range(200):
        env.step((-1.0, 0.0))
    out["heavy_pushed_without_tool"] = {"heavy_xy": env.obs[4:6].round(4).tolist(),
                                        "agent_x": round(float(env.obs[0]), 4),
                                        "held": env.obs[12:16].tolist()}
    steps = 0
    while not env.held[TOOL] and steps < 400:
        env.step((1.0, 0.0))
        steps += 1
    rel0 = env.obs[2:4] - env.obs[0:2]
    for _ in range(60):
        env.step((0.0, 1.0))
    rel1 = env.obs[2:4] - env.obs[0:2]
    out["tool_weld"] = {"steps_to_pick": steps, "offset_at_pick": rel0.round(4).tolist(),
                        "offset_60_steps_later": rel1.round(4).tolist(),
                        "held": env.obs[12:16].tolist()}
    steps = 0
    while not env.held[HEAVY] and steps < 800:
        dx, dy = env.obs[4] - env.obs[0], env.obs[5] - env.obs[1]
        n = math.hypot(dx, dy) or 1.0
        env.step((dx / n, dy / n))
        steps += 1
    for _ in range(100):
        env.step((1.0, 0.0))
    out["heavy_after_tool"] = {"steps_to_pick": steps, "held": env.obs[12:16].tolist(),
                               "agent_xy": env.obs[0:2].round(3).tolist(),
                               "heavy_xy": env.obs[4:6].round(3).tolist()}
    print(json.dumps(out, indent=1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per env")
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1, help="worker processes")
    ap.add_argument("--integrator", choices=sorted(INTEGRATORS), default="rk4")
    ap.add_argument("--warmup", type=int, default=200, help="untimed env steps per env")
    ap.add_argument("--pin", action="store_true",
                    help="pin worker w to CPU w (sched_setaffinity)")
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    ap.add_argument("--check", action="store_true", help="physics sanity checks only")
    a = ap.parse_args()
    print(f"mujoco {mujoco.__version__} numpy {np.__version__}", file=sys.stderr)
    if a.check:
        check()
        return
    done, secs = bench(a.steps, a.envs, a.workers, a.integrator, a.warmup, a.pin)
    rate = done / secs
    rec = {"engine": "mujoco", "integrator": a.integrator, "envs": a.envs,
           "workers": a.workers, "threads": a.workers, "env_steps_per_s": round(rate, 1),
           "mj_steps_per_s": round(rate * FRAME_SKIP, 1), "steps_per_env": a.steps,
           "seconds": round(secs, 4), "mujoco_version": mujoco.__version__}
    if a.json:
        print(json.dumps(rec))
    else:
        print(f"mujoco {a.integrator}: {a.envs} env(s) on {a.workers} worker(s): "
              f"{rate:,.0f} env steps/s ({rate * FRAME_SKIP:,.0f} mj_steps/s) "
              f"over {done} env steps in {secs:.3f} s")


if __name__ == "__main__":
    main()
