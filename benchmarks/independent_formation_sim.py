"""Independent numpy simulation of SPEC §2-§5 and §8 to check our FF+PD numbers against SPEC §10.

Nothing here imports hhypidrl's kinematics, control law or env: everything is re-derived from
SPEC. The only use of hhypidrl is the optional ``--crosscheck``, which takes the *initial
conditions* from ``FormationEnv.reset`` (same seed) and runs our env beside this simulation, so the
two can be compared episode by episode.

    .venv/bin/python benchmarks/independent_formation_sim.py                       # default table
    .venv/bin/python benchmarks/independent_formation_sim.py --crosscheck          # vs FormationEnv
    .venv/bin/python benchmarks/independent_formation_sim.py --variants            # SPEC §10 hunt
    .venv/bin/python benchmarks/independent_formation_sim.py --formation line --kd 0 --leader-speed instant

Assumptions the SPEC leaves open are flags (defaults = what our env and ``PursuitLeader`` do):
  --leader-speed amax|plaw|instant  reach 2.4 m/s at a_max (ours) / a = k_v (2.4 - v) / instantly
  --steer target|action             steering target clip(2 psi, +-phi_max) (ours) / action clip(2 psi, +-1)
  --omega backdiff|state|next       FF omega: wrap(theta_t - theta_{t-1})/dt (ours) / v_t tan(phi_t)/L /
                                    the rate of the coming step v_{t+1} tan(phi_{t+1})/L
  --read t|t1                       followers use the leader state at t (ours, synchronous) / at t+1
  --cen-scale C                     centripetal coefficient (ours 0.5; SPEC prints 1.0)
  --sat norm|axis|wheels|none       saturation by norm (SPEC) / per axis / per wheel (SPEC option) / none
  --cos-floor F                     leader speed target 2.4 max(cos psi, F) (slow down to turn)
  --average episode|pooled|all300   mean over steps of each episode then episodes (SPEC §8) /
                                    pooled over all steps / over 300 steps (episode does not end on reach)
  --heading uniform|target          spawn heading
  --no-collision-end                collisions do not end episodes
  --include-step0                   count the spawn error (step 0) in the average
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

# SPEC §1-§4 constants
DT, W, H, T_MAX = 0.1, 20.0, 20.0, 300
L_D, PHI_MAX, PHI_RATE, V_MAX, A_MAX = 0.5, math.pi / 6, math.pi / 3, 3.0, 2.0
VF_MAX, R_FF, R_FL, SPAWN_R = 5.4, 0.48, 0.643, 1.0
TARGET_R = 0.5
FORMATIONS = {
    "triangle": [(-2.0, 0.0), (-3.0, math.sqrt(3)), (-3.0, -math.sqrt(3))],
    "line": [(-2.0, 0.0), (-4.0, 0.0), (-6.0, 0.0)],
}


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def rot(v, th):
    """Rotate ``v [E, N, 2]`` by ``th [E]`` (O_L -> O_W)."""
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    return np.stack((c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]), -1)


def collided(p, pl):
    n = p.shape[1]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(n) * 1e9
    return (d < R_FF).reshape(len(p), -1).any(-1) | (np.linalg.norm(p - pl[:, None], axis=-1) < R_FL).any(-1)


def spawn(e, offsets, rng, heading="uniform"):
    start, target = np.empty((e, 2)), np.empty((e, 2))
    todo = np.arange(e)
    while todo.size:
        s, t = rng.uniform(2, 18, (todo.size, 2)), rng.uniform(2, 18, (todo.size, 2))
        ok = np.linalg.norm(s - t, axis=-1) >= 8.0
        start[todo[ok]], target[todo[ok]] = s[ok], t[ok]
        todo = todo[~ok]
    th = rng.uniform(-np.pi, np.pi, e)
    if heading == "target":
        d = target - start
        th = np.arctan2(d[:, 1], d[:, 0])
    slots = start[:, None] + rot(np.broadcast_to(offsets, (e, *offsets.shape)), th)
    p = slots.copy()
    todo = np.arange(e)
    while todo.size:
        r = SPAWN_R * np.sqrt(rng.uniform(size=(todo.size, len(offsets))))
        a = rng.uniform(0, 2 * np.pi, (todo.size, len(offsets)))
        q = slots[todo] + np.stack((r * np.cos(a), r * np.sin(a)), -1)
        bad = collided(q, start[todo])
        p[todo[~bad]] = q[~bad]
        todo = todo[bad]
    return start, target, th, p


def leader_action(x, y, th, v, target, o):
    """Pursuit leader: normalised action [a, delta] from the state at t."""
    psi = wrap(np.arctan2(target[:, 1] - y, target[:, 0] - x) - th)
    if o.steer == "target":
        delta = np.clip(o.steer_gain * psi / PHI_MAX, -1, 1)
    else:
        delta = np.clip(o.steer_gain * psi, -1, 1)
    vc = o.cruise * np.maximum(np.cos(psi), o.cos_floor) if o.cos_floor is not None else o.cruise
    if o.leader_speed == "plaw":
        a = np.clip(o.speed_gain * (vc - v) / A_MAX, -1, 1)
    else:  # amax (and instant, which overrides v afterwards)
        a = np.clip((vc - v) / (A_MAX * DT), -1, 1)
    return a, delta


def leader_step(x, y, th, v, phi, a, delta, o):
    v1 = np.clip(v + a * A_MAX * DT, 0, V_MAX)
    if o.leader_speed == "instant":
        v1 = np.full_like(v, o.cruise)
    phi1 = np.clip(phi + np.clip(delta * PHI_MAX - phi, -PHI_RATE * DT, PHI_RATE * DT), -PHI_MAX, PHI_MAX)
    return (x + v1 * np.cos(th) * DT, y + v1 * np.sin(th) * DT, wrap(th + v1 * np.tan(phi1) / L_D * DT), v1, phi1)


def simulate(o, spawn_state=None):
    """Run ``o.episodes`` episodes at once; returns per-episode AvgPosErr, AvgDistErr, success, steps."""
    offsets = np.array(FORMATIONS[o.formation])
    n, e = len(offsets), o.episodes
    rng = np.random.default_rng(o.seed)
    if spawn_state is None:
        x0, tgt, th, p = spawn(e, offsets, rng, o.heading)
    else:
        x0, tgt, th, p = spawn_state
    x, y = x0[:, 0].copy(), x0[:, 1].copy()
    v, phi = np.zeros(e), np.zeros(e)
    th_prev, om_prev = th.copy(), np.zeros(e)          # omega = alpha = 0 at reset
    d_star = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    b = o.tau / (o.tau + DT)

    def err_local(p, x, y, th):
        pd = np.stack((x, y), -1)[:, None] + rot(np.broadcast_to(offsets, (e, n, 2)), th)
        d = pd - p
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        return np.stack((c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]), -1), np.linalg.norm(d, axis=-1)

    e_loc, e_norm = err_local(p, x, y, th)
    e_prev, rate = e_loc.copy(), np.zeros_like(e_loc)
    alive = np.ones(e, bool)
    pos_hist, dist_hist, alive_hist, sat_hist, turn_v = [], [], [], [], []
    reached_any, coll_any = np.zeros(e, bool), np.zeros(e, bool)
    stopped = np.zeros(e, bool)  # leader reached target (for --average all300)

    def spacing(p):
        d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
        return (np.abs(d - d_star).sum(-1) / (n - 1)).mean(-1)

    if o.include_step0:
        pos_hist.append(e_norm.mean(-1)); dist_hist.append(spacing(p)); alive_hist.append(alive.copy())
    for t in range(T_MAX):
        a, delta = leader_action(x, y, th, v, tgt, o)
        if o.average == "all300":
            a = np.where(stopped, -1.0, a)
        x1, y1, th1, v1, phi1 = leader_step(x, y, th, v, phi, a, delta, o)
        if o.average == "all300":
            x1, y1, th1 = np.where(stopped, x, x1), np.where(stopped, y, y1), np.where(stopped, th, th1)
            v1 = np.where(stopped, 0.0, v1)
        # FF inputs
        if o.omega == "backdiff" and o.read == "t":
            om = wrap(th - th_prev) / DT
        elif o.omega == "backdiff":  # backward difference at t+1 when reading the new pose
            om = wrap(th1 - th) / DT
        elif o.omega == "state":
            om = v * np.tan(phi) / L_D
        else:  # next: the rate the leader will actually turn at during this step
            om = wrap(th1 - th) / DT
        al = (om - om_prev) / DT
        if o.read == "t":
            vl, thl, el, rl = (v1 if o.v_next else v), th, e_loc, rate
        else:  # followers react to the leader's new pose (sequential stepping)
            vl, thl = v1, th1
            el, _ = err_local(p, x1, y1, th1)
            rl = b * rate + (1 - b) * (el - e_prev) / DT if o.derivative == "filtered" else (el - e_prev) / DT
            if t == 0:
                rl = np.zeros_like(el)
        X, Y = offsets[:, 0], offsets[:, 1]
        perp = np.stack((-Y, X), -1)[None]
        ff = np.zeros((e, n, 2))
        ff[..., 0] += vl[:, None]
        ff += om[:, None, None] * perp
        cs = np.array([-1.0, -1.0]) if o.ff_signs == "derived" else np.array([-1.0, 1.0])
        ff += o.cen_scale * DT * (om ** 2)[:, None, None] * cs * offsets[None]
        ff += (1.0 if o.ff_signs == "derived" else -1.0) * DT * al[:, None, None] * perp
        cmd = (ff if o.ff else 0.0) + o.kp * el + o.kd * rl
        vw = rot(cmd, thl)
        need = np.linalg.norm(vw, axis=-1)
        sat_hist.append((need > VF_MAX).mean(-1) * alive)
        psi_t = np.abs(wrap(np.arctan2(tgt[:, 1] - y, tgt[:, 0] - x) - th))
        turn_v.append(np.where(alive & (psi_t > np.pi / 4), v1, np.nan))
        if o.sat == "norm":
            sp = np.linalg.norm(vw, axis=-1, keepdims=True)
            vw = vw * np.minimum(1.0, VF_MAX / np.maximum(sp, 1e-12))
        elif o.sat == "axis":
            vw = np.clip(vw, -VF_MAX, VF_MAX)
        elif o.sat == "wheels":  # three wheels at 0, 2pi/3, 4pi/3, no spin, each wheel rim speed <= 5.4 m/s
            ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
            wheel = -np.sin(ang) * vw[..., :1] + np.cos(ang) * vw[..., 1:]
            peak = np.abs(wheel).max(-1, keepdims=True)
            vw = vw * np.minimum(1.0, VF_MAX / np.maximum(peak, 1e-12))
        p1 = p + vw * DT
        # state at t+1
        e1, en1 = err_local(p1, x1, y1, th1)
        if o.read == "t":
            r1 = b * rate + (1 - b) * (e1 - e_loc) / DT if o.derivative == "filtered" else (e1 - e_loc) / DT
            rate = r1
        else:
            rate = rl
            e_prev = el
        reach = np.hypot(tgt[:, 0] - x1, tgt[:, 1] - y1) < TARGET_R
        out = (x1 < 0) | (x1 > W) | (y1 < 0) | (y1 > H)
        col = collided(p1, np.stack((x1, y1), -1))
        pos_hist.append(en1.mean(-1)); dist_hist.append(spacing(p1)); alive_hist.append(alive.copy())
        reached_any |= reach & alive
        coll_any |= col & alive
        if o.average == "all300":
            stopped |= reach
            ends = out | (col & o.collision_end)
        else:
            ends = reach | out | (col & o.collision_end)
        alive &= ~ends
        th_prev, om_prev = th, om
        x, y, th, v, phi, p, e_loc, e_norm = x1, y1, th1, v1, phi1, p1, e1, en1
        if not alive.any():
            break
    P, D, A = np.array(pos_hist).T, np.array(dist_hist).T, np.array(alive_hist).T.astype(float)
    steps = A.sum(-1)
    tail_n = np.maximum(np.ceil(0.3 * steps - 1e-9), 1)
    idx = np.arange(A.shape[1])
    tail = A * (idx >= (steps - tail_n)[:, None])
    succ = reached_any & ~coll_any & ((P * tail).sum(-1) / tail.sum(-1) < 0.5) & ((D * tail).sum(-1) / tail.sum(-1) < 0.5)
    if o.average == "pooled":
        pos = np.full(e, (P * A).sum() / A.sum())
        dist = np.full(e, (D * A).sum() / A.sum())
    else:
        pos, dist = (P * A).sum(-1) / steps, (D * A).sum(-1) / steps
    first20 = (P * A)[:, :20].sum(-1) / steps  # part of each episode's AvgPosErr earned in its first 2 s
    return dict(avg_pos_err=pos, avg_dist_err=dist, success=succ, steps=steps, reached=reached_any, collided=coll_any,
                first20=first20, sat_frac=np.array(sat_hist).sum(0) / steps,
                turn_speed=np.nanmean(np.array(turn_v)) if np.isfinite(np.array(turn_v)).any() else np.nan)


def summary(r):
    return (f"{r['avg_pos_err'].mean():.3f}", f"{r['avg_dist_err'].mean():.3f}",
            f"{100 * r['success'].mean():.1f}", f"{100 * r['collided'].mean():.1f}", f"{r['steps'].mean():.1f}")


def parser():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--formation", choices=sorted(FORMATIONS), default="triangle")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kp", type=float, default=5.0)
    p.add_argument("--kd", type=float, default=1.5)
    p.add_argument("--no-ff", dest="ff", action="store_false")
    p.add_argument("--derivative", choices=("filtered", "raw"), default="filtered")
    p.add_argument("--tau", type=float, default=0.1)
    p.add_argument("--ff-signs", choices=("derived", "paper"), default="derived")
    p.add_argument("--cen-scale", type=float, default=0.5)
    p.add_argument("--cruise", type=float, default=2.4)
    p.add_argument("--steer-gain", type=float, default=2.0)
    p.add_argument("--speed-gain", type=float, default=1.0, help="k_v [1/s] for --leader-speed plaw")
    p.add_argument("--leader-speed", choices=("amax", "plaw", "instant"), default="amax")
    p.add_argument("--steer", choices=("target", "action"), default="target")
    p.add_argument("--omega", choices=("backdiff", "state", "next"), default="backdiff")
    p.add_argument("--v-next", action="store_true", help="FF v_lin uses v_{t+1} (the speed the leader moves with)")
    p.add_argument("--read", choices=("t", "t1"), default="t")
    p.add_argument("--sat", choices=("norm", "axis", "wheels", "none"), default="norm")
    p.add_argument("--cos-floor", type=float, default=None,
                   help="leader speed target cruise * max(cos psi, FLOOR): slows down for sharp turns")
    p.add_argument("--average", choices=("episode", "pooled", "all300"), default="episode")
    p.add_argument("--heading", choices=("uniform", "target"), default="uniform")
    p.add_argument("--no-collision-end", dest="collision_end", action="store_false")
    p.add_argument("--include-step0", action="store_true")
    p.add_argument("--crosscheck", action="store_true", help="compare with hhypidrl's FormationEnv on its spawn")
    p.add_argument("--variants", action="store_true", help="run the table of variants for SPEC §10")
    return p


CONTROLLERS = {  # SPEC §10 rows
    "FF+PD": [], "FF+P": ["--kd", "0"], "paperFF+P": ["--kd", "0", "--ff-signs", "paper"],
    "FF+PD raw": ["--derivative", "raw"], "P only": ["--no-ff", "--kd", "0"],
}


def crosscheck(o):
    """Our FormationEnv vs this simulation on the env's own spawn (same seed): per-episode differences."""
    import torch
    torch.set_num_threads(1)
    from hhypidrl.agents.scripted import PursuitLeader
    from hhypidrl.config import ControlConfig, FollowerConfig, FormationConfig, FormationEnvConfig
    from hhypidrl.envs import FormationEnv
    from hhypidrl.follower_eval import run_episodes
    ctrl = ControlConfig(derivative=o.derivative, ff_signs=o.ff_signs, ff_centripetal_scale=o.cen_scale, kd=o.kd,
                         kp=o.kp, use_ff=o.ff, use_pd=True, use_rl=False)
    cfg = FormationEnvConfig(formation=FormationConfig(name=o.formation), control=ctrl,
                             follower=FollowerConfig(max_speed=VF_MAX if o.sat == "norm" else 1e6))
    leader = PursuitLeader(cruise_speed=o.cruise, steer_gain=o.steer_gain)
    if o.cos_floor is not None or o.steer != "target" or o.leader_speed != "amax":
        class VariantLeader(PursuitLeader):  # this file's leader_action on the env's observation
            def forward(self, td):
                obs = td.get("observation").double().numpy()
                v, psi = obs[:, 3] * V_MAX, obs[:, 7] * math.pi
                a, delta = leader_action(np.zeros_like(v), np.zeros_like(v), -psi, v,
                                         np.stack((np.ones_like(v), np.zeros_like(v)), -1), o)
                td.set("action", torch.as_tensor(np.stack((a, delta), -1), dtype=torch.float32))
                return td
        if o.leader_speed == "instant":
            raise SystemExit("--crosscheck cannot model --leader-speed instant in the env")
        leader = VariantLeader(cruise_speed=o.cruise, steer_gain=o.steer_gain)
    env = FormationEnv(cfg, batch_size=[o.episodes], leader_policy=leader)
    env.set_seed(o.seed)
    td = env.reset()
    st = (td["leader_pose"][:, :2].double().numpy(), td["leader_target"].double().numpy(),
          td["leader_pose"][:, 2].double().numpy(), td["followers", "position"].double().numpy())
    ours = run_episodes(env, seed=o.seed)
    mine = simulate(o, spawn_state=st)
    d = np.abs(ours["avg_pos_err"].double().numpy() - mine["avg_pos_err"])
    ds = np.abs(ours["steps"].double().numpy() - mine["steps"])
    print(f"crosscheck {o.formation} kd={o.kd} ff={o.ff} sat={o.sat}: env AvgPosErr {float(ours['avg_pos_err'].mean()):.4f}, "
          f"numpy {mine['avg_pos_err'].mean():.4f}; max |diff| per episode {d.max():.2e}, "
          f"episodes with different length {(ds > 0).sum()}")
    return d.max()


VARIANTS = [  # (name, extra flags) one assumption at a time, then combinations
    ("ours (baseline)", []),
    ("c = 1.0 (SPEC printed)", ["--cen-scale", "1.0"]),
    ("steer action clip(2psi, +-1)", ["--steer", "action"]),
    ("speed: P-law k_v = 1/s", ["--leader-speed", "plaw"]),
    ("speed: instant 2.4 m/s", ["--leader-speed", "instant"]),
    ("omega = v_t tan(phi_t)/L", ["--omega", "state"]),
    ("omega = coming step's rate", ["--omega", "next"]),
    ("omega next + v_{t+1}", ["--omega", "next", "--v-next"]),
    ("read leader at t+1", ["--read", "t1"]),
    ("saturate per axis", ["--sat", "axis"]),
    ("no saturation", ["--sat", "none"]),
    ("average pooled over steps", ["--average", "pooled"]),
    ("average over 300 steps (leader stops)", ["--average", "all300"]),
    ("heading faces target", ["--heading", "target"]),
    ("collisions do not end", ["--no-collision-end"]),
    ("include step 0", ["--include-step0"]),
    ("speed: P-law k_v = 0.7/s, c = 1", ["--leader-speed", "plaw", "--speed-gain", "0.7", "--cen-scale", "1.0"]),
    ("speed target 2.4 max(cos psi, 0.3)", ["--cos-floor", "0.3"]),
    ("speed target 2.4 max(cos psi, 0.4)", ["--cos-floor", "0.4"]),
    ("speed target 2.4 max(cos psi, 0.4), c = 1", ["--cos-floor", "0.4", "--cen-scale", "1.0"]),
    ("speed target 2.4 max(cos psi, 0.5)", ["--cos-floor", "0.5"]),
]


def main(argv=None):
    p = parser()
    o = p.parse_args(argv)
    t0 = time.perf_counter()
    if o.crosscheck:
        crosscheck(o)
        return
    if o.variants:
        base = [a for a in (argv or []) if a != "--variants"]
        print(f"| variant | triangle FF+PD | line FF+PD | triangle FF+P | triangle paper FF+P | triangle raw | triangle P only |")
        print("|---|---|---|---|---|---|---|")
        print("| SPEC §10 | 0.120 | 0.337 | 0.078 | 0.163 | 0.49 | 0.58 |")
        for name, extra in VARIANTS:
            cells = []
            for form, ctrl in (("triangle", "FF+PD"), ("line", "FF+PD"), ("triangle", "FF+P"),
                               ("triangle", "paperFF+P"), ("triangle", "FF+PD raw"), ("triangle", "P only")):
                r = simulate(p.parse_args(base + extra + CONTROLLERS[ctrl] + ["--formation", form]))
                cells.append(f"{r['avg_pos_err'].mean():.3f}")
            print(f"| {name} (`{' '.join(extra)}`) | " + " | ".join(cells) + " |", flush=True)
        print(f"wall {time.perf_counter() - t0:.1f} s")
        return
    r = simulate(o)
    m = summary(r)
    print(f"{o.formation}: AvgPosErr {m[0]} m, AvgDistErr {m[1]} m, success {m[2]} %, collided {m[3]} %, "
          f"steps {m[4]}  ({o.episodes} episodes, seed {o.seed}, {time.perf_counter() - t0:.1f} s)")
    print(f"  of AvgPosErr, earned in steps 1-20: {r['first20'].mean():.3f} m; saturated follower-steps "
          f"{100 * r['sat_frac'].mean():.1f} %; mean leader speed while |psi| > pi/4: {r['turn_speed']:.2f} m/s")


if __name__ == "__main__":
    main()
