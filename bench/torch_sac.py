#!/usr/bin/env python3
"""PyTorch CPU peer of cwyc's SAC update (workload of docs/sac.md P1).

Workload: batch 64, input 24 (obs+goal), action 2, hidden 2 x 256 ReLU; tanh-Gaussian policy
with log-std = MIN + 0.5 (MAX - MIN)(tanh(x) + 1), MIN = -5, MAX = 2, stable log-prob; twin Q
(input 26) + 2 target Qs; auto-entropy (target -2, SB3 form); Adam lr 3e-4 (0.9, 0.999),
eps 1e-8, no weight decay; Polyak tau 5e-3; gamma 0.99. One learner-step = critic update
(target from the current policy's next action) -> actor update with the critics frozen ->
temperature update -> soft target update. Batches are pre-generated (sampling not timed).

Layouts:
  tuned     one learner, nn.Linear; critics requires_grad_(False) in the actor loss,
            Adam(fused=True) (else foreach), torch._foreach_lerp_ for Polyak (docs/sac.md P14).
  ensemble  T tasks in one graph: policies (T,in,out), twin Q of all tasks (2T,in,out),
            layers via torch.baddbmm; one loss = sum of the tasks' losses (parameters are
            disjoint and Adam is elementwise, so each task gets exactly its own update).

Reported (JSON lines, `--json`):
  tuned_1t       ms per learner-step, one learner, 1 thread
  ensemble_T5_2t seconds per cycle (5 learners x 200 steps), ensemble T=5, 2 threads
  2proc_T3_T2    seconds per cycle, 2 processes (ensemble T=3 and T=2, 1 thread each),
                 each round started together on a barrier; cycle = last end - first start
  cycle_best     the better of the two
  ensemble_T5_1t (info) seconds per cycle, ensemble T=5 on 1 thread
  infer_b1       batch-1 policy inference (numpy -> from_numpy -> actor -> tanh(mean) ->
                 numpy) under torch.inference_mode(), us per call, 1 thread
Timing: 30 warm-up steps, then the median over --rounds (5) rounds of 200 steps.

    python bench/torch_sac.py --json            # full run (~1-2 min on a quiet 2-core box)
    python bench/torch_sac.py --json --quick    # smoke test: 2 rounds of 20 steps
    python bench/torch_sac.py --check           # ensemble T=1 == tuned, same seed
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

OBS = 24  # obs + goal
ACT = 2
HID = 256
BATCH = 64
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
LR = 3e-4
TAU = 5e-3
GAMMA = 0.99
TARGET_ENT = -float(ACT)
C0 = -0.5 * math.log(2 * math.pi) - math.log(4.0)  # per action dim, stable tanh log-prob
N_BATCHES = 8  # pre-generated batches, cycled


def make_adam(params):
    """Adam(fused=True) where this build supports it on CPU, else foreach."""
    params = list(params)
    try:
        opt = torch.optim.Adam(params, lr=LR, betas=(0.9, 0.999), eps=1e-8,
                               weight_decay=0.0, fused=True)
        return opt, "fused"
    except (RuntimeError, TypeError, ValueError):
        opt = torch.optim.Adam(params, lr=LR, betas=(0.9, 0.999), eps=1e-8,
                               weight_decay=0.0, foreach=True)
        return opt, "foreach"


def squash(mean, log_std):
    """Reparameterised tanh-Gaussian sample and its stable log-prob (sum over actions)."""
    eps = torch.randn_like(mean)
    u = mean + log_std.exp() * eps
    a = torch.tanh(u)
    au = u.abs()
    logp = (C0 - 0.5 * eps * eps - log_std
            + 2.0 * (au + torch.log1p(torch.exp(-2.0 * au)))).sum(-1, keepdim=True)
    return a, logp


def rescale_log_std(x):
    return LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(x) + 1.0)


# -- tuned: one learner ------------------------------------------------------------------
class QNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1 = nn.Linear(OBS + ACT, HID)
        self.l2 = nn.Linear(HID, HID)
        self.l3 = nn.Linear(HID, 1)

    def forward(self, x):
        return self.l3(F.relu(self.l2(F.relu(self.l1(x)))))


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1 = nn.Linear(OBS, HID)
        self.l2 = nn.Linear(HID, HID)
        self.mu = nn.Linear(HID, ACT)
        self.ls = nn.Linear(HID, ACT)

    def forward(self, x):
        h = F.relu(self.l2(F.relu(self.l1(x))))
        return self.mu(h), rescale_log_std(self.ls(h))

    def sample(self, x):
        return squash(*self(x))

    def act(self, x):
        return torch.tanh(self(x)[0])


class TunedSAC:
    def __init__(self):
        self.actor = Actor()
        self.q1, self.q2 = QNet(), QNet()
        self.q1t, self.q2t = QNet(), QNet()
        self.q1t.load_state_dict(self.q1.state_dict())
        self.q2t.load_state_dict(self.q2.state_dict())
        for p in list(self.q1t.parameters()) + list(self.q2t.parameters()):
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.qparams = list(self.q1.parameters()) + list(self.q2.parameters())
        self.tparams = list(self.q1t.parameters()) + list(self.q2t.parameters())
        self.q_opt, self.adam_kind = make_adam(self.qparams)
        self.pi_opt, _ = make_adam(self.actor.parameters())
        self.a_opt, _ = make_adam([self.log_alpha])

    def step(self, b):
        obs, act, rew, nd, nobs = b
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            a2, lp2 = self.actor.sample(nobs)
            qin2 = torch.cat([nobs, a2], 1)
            y = rew + GAMMA * nd * (torch.min(self.q1t(qin2), self.q2t(qin2)) - alpha * lp2)
        qin = torch.cat([obs, act], 1)
        q_loss = F.mse_loss(self.q1(qin), y) + F.mse_loss(self.q2(qin), y)
        self.q_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_opt.step()
        for p in self.qparams:
            p.requires_grad_(False)
        a, lp = self.actor.sample(obs)
        qin = torch.cat([obs, a], 1)
        pi_loss = (alpha * lp - torch.min(self.q1(qin), self.q2(qin))).mean()
        self.pi_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        self.pi_opt.step()
        for p in self.qparams:
            p.requires_grad_(True)
        a_loss = -(self.log_alpha * (lp.detach() + TARGET_ENT)).mean()
        self.a_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        self.a_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.tparams, self.qparams, TAU)
        return q_loss.detach(), pi_loss.detach()


# -- ensemble: T learners in one graph ----------------------------------------------------
class EnsLinear(nn.Module):
    """E independent Linear(in, out) layers: y = baddbmm(b, x, W), W (E,in,out), x (E,B,in)."""

    def __init__(self, e, i, o):
        super().__init__()
        k = 1.0 / math.sqrt(i)  # nn.Linear's default init range
        self.w = nn.Parameter(torch.empty(e, i, o).uniform_(-k, k))
        self.b = nn.Parameter(torch.empty(e, 1, o).uniform_(-k, k))

    def forward(self, x):
        return torch.baddbmm(self.b, x, self.w)


class EnsQ(nn.Module):
    def __init__(self, e):
        super().__init__()
        self.l1 = EnsLinear(e, OBS + ACT, HID)
        self.l2 = EnsLinear(e, HID, HID)
        self.l3 = EnsLinear(e, HID, 1)

    def forward(self, x):
        return self.l3(F.relu(self.l2(F.relu(self.l1(x)))))


class EnsActor(nn.Module):
    def __init__(self, e):
        super().__init__()
        self.l1 = EnsLinear(e, OBS, HID)
        self.l2 = EnsLinear(e, HID, HID)
        self.mu = EnsLinear(e, HID, ACT)
        self.ls = EnsLinear(e, HID, ACT)

    def forward(self, x):
        h = F.relu(self.l2(F.relu(self.l1(x))))
        return self.mu(h), rescale_log_std(self.ls(h))

    def sample(self, x):
        return squash(*self(x))

    def act(self, x):
        return torch.tanh(self(x)[0])


class EnsembleSAC:
    """T SAC learners; critic members [q1 of tasks 0..T-1, q2 of tasks 0..T-1]."""

    def __init__(self, t):
        self.t = t
        self.actor = EnsActor(t)
        self.q = EnsQ(2 * t)
        self.qt = EnsQ(2 * t)
        self.qt.load_state_dict(self.q.state_dict())
        for p in self.qt.parameters():
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(t, 1, 1, requires_grad=True)
        self.qparams = list(self.q.parameters())
        self.tparams = list(self.qt.parameters())
        self.q_opt, self.adam_kind = make_adam(self.qparams)
        self.pi_opt, _ = make_adam(self.actor.parameters())
        self.a_opt, _ = make_adam([self.log_alpha])

    def _minq(self, net, x):
        q = net(torch.cat([x, x], 0))
        return torch.min(q[: self.t], q[self.t:])

    def step(self, b):
        obs, act, rew, nd, nobs = b  # (T,B,·)
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            a2, lp2 = self.actor.sample(nobs)
            y = rew + GAMMA * nd * (self._minq(self.qt, torch.cat([nobs, a2], 2)) - alpha * lp2)
        qin = torch.cat([obs, act], 2)
        q = self.q(torch.cat([qin, qin], 0))
        q_loss = (q - torch.cat([y, y], 0)).pow(2).mean(dim=(1, 2)).sum()
        self.q_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_opt.step()
        for p in self.qparams:
            p.requires_grad_(False)
        a, lp = self.actor.sample(obs)
        pi_loss = (alpha * lp - self._minq(self.q, torch.cat([obs, a], 2))).mean(dim=(1, 2)).sum()
        self.pi_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        self.pi_opt.step()
        for p in self.qparams:
            p.requires_grad_(True)
        a_loss = -(self.log_alpha * (lp.detach() + TARGET_ENT)).mean(dim=(1, 2)).sum()
        self.a_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        self.a_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.tparams, self.qparams, TAU)
        return q_loss.detach(), pi_loss.detach()


# -- data and timing -----------------------------------------------------------------------
def make_batches(t=None, seed=0):
    """N_BATCHES pre-generated batches (obs, act, rew, not_done, next_obs); (T,B,·) if t."""
    g = torch.Generator().manual_seed(seed)
    lead = (BATCH,) if t is None else (t, BATCH)
    out = []
    for _ in range(N_BATCHES):
        obs = torch.randn(*lead, OBS, generator=g)
        act = torch.rand(*lead, ACT, generator=g) * 2 - 1
        rew = -(torch.rand(*lead, 1, generator=g) > 0.9).float()  # sparse -1/0 rewards
        nd = (torch.rand(*lead, 1, generator=g) > 0.02).float()
        nobs = obs + 0.05 * torch.randn(*lead, OBS, generator=g)
        out.append((obs, act, rew, nd, nobs))
    return out


def time_rounds(learner, batches, warmup, rounds, steps, barrier=None):
    """Returns per-round (start, end) perf_counter stamps after `warmup` steps."""
    k = 0
    for _ in range(warmup):
        learner.step(batches[k % N_BATCHES])
        k += 1
    stamps = []
    for _ in range(rounds):
        if barrier is not None:
            barrier.wait()
        t0 = time.perf_counter()
        for _ in range(steps):
            learner.step(batches[k % N_BATCHES])
            k += 1
        stamps.append((t0, time.perf_counter()))
    return stamps


def _proc_worker(args):
    t, threads, warmup, rounds, steps, barrier, seed = args
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    learner = EnsembleSAC(t)
    return time_rounds(learner, make_batches(t, seed), warmup, rounds, steps, barrier)


def bench_tuned(threads, warmup, rounds, steps):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    learner = TunedSAC()
    st = time_rounds(learner, make_batches(None), warmup, rounds, steps)
    per = [(b - a) / steps * 1e3 for a, b in st]
    return statistics.median(per), per, learner.adam_kind


def bench_ensemble(t, threads, warmup, rounds, steps):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    learner = EnsembleSAC(t)
    st = time_rounds(learner, make_batches(t), warmup, rounds, steps)
    per = [b - a for a, b in st]  # seconds per `steps` ensemble steps
    return statistics.median(per), per


def bench_two_procs(ts, warmup, rounds, steps):
    ctx = mp.get_context("spawn")  # no fork after torch has started its thread pools
    with ctx.Manager() as manager:
        barrier = manager.Barrier(len(ts))
        jobs = [(t, 1, warmup, rounds, steps, barrier, 100 + i) for i, t in enumerate(ts)]
        with ctx.Pool(len(ts)) as pool:
            res = pool.map(_proc_worker, jobs)
    per = [max(r[i][1] for r in res) - min(r[i][0] for r in res) for i in range(rounds)]
    return statistics.median(per), per


def bench_infer(calls, rounds):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    actor = Actor()
    x = np.random.default_rng(0).standard_normal(OBS).astype(np.float32)
    per = []
    with torch.inference_mode():
        for _ in range(200):
            actor.act(torch.from_numpy(x).unsqueeze(0)).numpy()
        for _ in range(rounds):
            t0 = time.perf_counter()
            for _ in range(calls):
                a = actor.act(torch.from_numpy(x).unsqueeze(0))[0].numpy()
            per.append((time.perf_counter() - t0) / calls * 1e6)
    assert a.shape == (ACT,)
    return statistics.median(per), per


# -- check: ensemble T=1 reproduces the tuned learner ----------------------------------------
def check(steps=5):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    tuned = TunedSAC()
    ens = EnsembleSAC(1)
    with torch.no_grad():
        for dst, src in ((ens.actor.l1, tuned.actor.l1), (ens.actor.l2, tuned.actor.l2),
                         (ens.actor.mu, tuned.actor.mu), (ens.actor.ls, tuned.actor.ls)):
            dst.w[0].copy_(src.weight.T)
            dst.b[0, 0].copy_(src.bias)
        for net, qs in ((ens.q, (tuned.q1, tuned.q2)), (ens.qt, (tuned.q1t, tuned.q2t))):
            for m, qn in enumerate(qs):
                for dst, src in ((net.l1, qn.l1), (net.l2, qn.l2), (net.l3, qn.l3)):
                    dst.w[m].copy_(src.weight.T)
                    dst.b[m, 0].copy_(src.bias)
    batches = make_batches(None)
    worst = 0.0
    for k in range(steps):
        b = batches[k % N_BATCHES]
        torch.manual_seed(1000 + k)
        ql_t, pl_t = tuned.step(b)
        torch.manual_seed(1000 + k)
        ql_e, pl_e = ens.step(tuple(x.unsqueeze(0) for x in b))
        print(f"step {k}: q_loss tuned {ql_t.item():.6f} ens {ql_e.item():.6f} | "
              f"pi_loss tuned {pl_t.item():.6f} ens {pl_e.item():.6f}")
    pairs = [(ens.actor.l2.w[0], tuned.actor.l2.weight.T), (ens.q.l2.w[1], tuned.q2.l2.weight.T),
             (ens.qt.l1.w[0], tuned.q1t.l1.weight.T), (ens.log_alpha.reshape(1), tuned.log_alpha)]
    for a, b in pairs:
        worst = max(worst, (a - b).abs().max().item())
    ok = worst < 1e-4
    # stable log-prob against torch.distributions in float64
    torch.manual_seed(7)
    mean = torch.randn(1000, ACT, dtype=torch.float64) * 3
    log_std = rescale_log_std(torch.randn(1000, ACT, dtype=torch.float64) * 2)
    torch.manual_seed(8)
    a_s, lp = squash(mean, log_std)
    torch.manual_seed(8)
    u = mean + log_std.exp() * torch.randn_like(mean)
    ref = (torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
           - torch.log(1 - torch.tanh(u) ** 2)).sum(-1, keepdim=True)
    fin = torch.isfinite(ref) & (u.abs() < 8).all(-1, keepdim=True)  # naive ref loses digits beyond
    lp_err = (lp[fin] - ref[fin]).abs().max().item()
    print(f"log-prob vs torch.distributions (float64, {int(fin.sum())} samples with |u| < 8): "
          f"max |diff| {lp_err:.2e}; tanh(u) == a: {torch.allclose(torch.tanh(u), a_s)}")
    ok = ok and lp_err < 1e-6
    print(f"max |param diff| after {steps} steps: {worst:.3e} -> {'OK' if ok else 'MISMATCH'}")
    print(f"log_alpha after {steps} steps: {tuned.log_alpha.item():.6f} "
          f"(expected -{steps}*{LR} = {-steps * LR:.6f} while logpi + H > 0, Adam's first steps)")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print JSON lines")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200, help="steps per round (= one cycle)")
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--infer-calls", type=int, default=5000)
    ap.add_argument("--quick", action="store_true", help="2 rounds x 20 steps, warm-up 5")
    ap.add_argument("--only", default="", help="comma list: tuned,ensemble,procs,infer")
    ap.add_argument("--check", action="store_true", help="ensemble T=1 vs tuned, then exit")
    a = ap.parse_args()
    if a.quick:
        a.rounds, a.steps, a.warmup, a.infer_calls = 2, 20, 5, 500
    print(f"torch {torch.__version__} numpy {np.__version__} "
          f"mkl {torch.backends.mkl.is_available()} "
          f"cpu {torch.backends.cpu.get_cpu_capability()}", file=sys.stderr)
    if a.check:
        sys.exit(0 if check() else 1)
    only = set(filter(None, a.only.split(","))) or {"tuned", "ensemble", "procs", "infer"}
    base = {"peer": "torch", "torch_version": torch.__version__, "rounds": a.rounds,
            "steps_per_round": a.steps}
    scale = 200.0 / a.steps  # cycle_s is always per 200-step cycle
    recs = []

    def emit(rec):
        rec = {**base, **rec}
        recs.append(rec)
        if a.json:
            print(json.dumps(rec), flush=True)
        else:
            print(", ".join(f"{k}={v}" for k, v in rec.items() if k != "peer"), flush=True)

    if "tuned" in only:
        med, per, kind = bench_tuned(1, a.warmup, a.rounds, a.steps)
        emit({"name": "tuned_1t", "ms_per_step": round(med, 4), "threads": 1,
              "adam": kind, "per_round": [round(x, 4) for x in per]})
    cycles = []
    if "ensemble" in only:
        med, per = bench_ensemble(5, 2, a.warmup, a.rounds, a.steps)
        cyc = med * scale
        cycles.append(("ensemble_T5_2t", cyc))
        emit({"name": "ensemble_T5_2t", "cycle_s": round(cyc, 4), "threads": 2,
              "ms_per_learner_step": round(cyc, 4),
              "per_round": [round(x * scale, 4) for x in per]})
    if "ensemble" in only:  # informational; not part of cycle_best (see README)
        med, per = bench_ensemble(5, 1, a.warmup, a.rounds, a.steps)
        emit({"name": "ensemble_T5_1t", "cycle_s": round(med * scale, 4), "threads": 1,
              "ms_per_learner_step": round(med * scale, 4),
              "per_round": [round(x * scale, 4) for x in per]})
    if "procs" in only:
        med, per = bench_two_procs((3, 2), a.warmup, a.rounds, a.steps)
        cyc = med * scale
        cycles.append(("2proc_T3_T2", cyc))
        emit({"name": "2proc_T3_T2", "cycle_s": round(cyc, 4), "threads": 2,
              "threads_per_proc": 1, "ms_per_learner_step": round(cyc, 4),
              "per_round": [round(x * scale, 4) for x in per]})
    if cycles:
        name, cyc = min(cycles, key=lambda c: c[1])
        emit({"name": "cycle_best", "cycle_s": round(cyc, 4), "threads": 2, "from": name})
    if "infer" in only:
        med, per = bench_infer(a.infer_calls, a.rounds)
        emit({"name": "infer_b1", "infer_us": round(med, 2), "threads": 1,
              "per_round": [round(x, 2) for x in per]})


if __name__ == "__main__":
    main()
