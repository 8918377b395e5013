"""The C fast path of RaycastArena (zltorch/kernels/arena.c) against the torch reference path.

Same arena, ``backend="c"`` versus ``backend="torch"``, on >= 1000 random poses near walls (all
headings) and on a few hundred random action sequences, float32 and float64:

* energies agree to 1e-5 relative (float32; the C path mirrors torch operation for operation
  except sin / cos, libm versus torch's own, which differ by one ulp on a few per cent of float32
  arguments) and to 1e-9 (float64) at clear poses; at the extra unfiltered poses, where the robot
  overlaps a wall (never reached by a move), float32 energies can be ill-conditioned and
  differences up to 1e-4 are accepted there and reported;
* sensor bits, collision flags and whole trajectories (sensors, flags, poses, counters) agree.

A disagreement is accepted only as a *reported* rounding flip: a sensor bit whose float64 energy is
within 1e-6 of the threshold, an energy whose cone has a ray decision (hit / miss, nearest segment)
within ``1e-6 * arena.size`` cm of flipping, or a collision flag that the float64 torch path itself
flips within ``1e-6 * arena.size`` cm / 1e-6 rad of the pose. Each one is printed and issued as a
warning (so it shows in pytest's summary); anything else fails.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from zltorch.arena import RaycastArena
from zltorch.kernels.arena_kernel import arena_kernel_available, arena_kernel_info
from zltorch.reference import random_clear_poses, wholly_clear

torch.set_num_threads(1)

pytestmark = pytest.mark.skipif(not arena_kernel_available(),
                                reason="C arena kernel unavailable: "
                                       f"{arena_kernel_info()['reason']}")


REL = 1e-6  # "within 1e-6 of the threshold"


def fmt(pose) -> str:
    return "(" + ", ".join(f"{float(v):.9g}" for v in pose) + ")"


def report(msg: str) -> None:
    print("ROUNDING FLIP:", msg)
    warnings.warn(f"arena fast path rounding flip: {msg}", UserWarning, stacklevel=2)


def near_wall_poses(arena: RaycastArena, n: int, seed: int) -> list[tuple[float, float, float]]:
    """Poses within 8 cm of a random wall point, any heading, NOT filtered for clearance (the robot
    may touch or overlap a wall: outcomes / sense must agree there too)."""
    rng = np.random.default_rng(seed)
    segs = arena.segments.numpy()
    out = []
    for _ in range(n):
        ax, ay, bx, by = segs[rng.integers(len(segs))]
        u = rng.random()
        out.append((ax + u * (bx - ax) + rng.uniform(-8, 8),
                    ay + u * (by - ay) + rng.uniform(-8, 8),
                    rng.uniform(-2 * math.pi, 4 * math.pi)))
    return out


# ----------------------------------------------------------------------------- explanations
def ray_margin(arena: RaycastArena, x: float, y: float, th: float, k: int) -> float:
    """Smallest distance (cm, float64, all segments) by which any ray of cone k is from flipping
    a decision: a hit condition (0 < t <= reach, 0 <= s <= 1) or the nearest-segment choice."""
    seg = arena.segments.numpy()
    a, d = seg[:, :2], seg[:, 2:] - seg[:, :2]
    L = np.hypot(d[:, 0], d[:, 1])
    pf, pl = arena.sensor_positions[k].tolist()
    c, s = math.cos(th), math.sin(th)
    o = np.array([x + pf * c - pl * s, y + pf * s + pl * c])
    best = math.inf
    for off in arena.ray_offsets.tolist():
        ang = th + arena.sensor_angles[k].item() + off
        u = np.array([math.cos(ang), math.sin(ang)])
        w = a - o
        den = u[0] * d[:, 1] - u[1] * d[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[:, 0] * d[:, 1] - w[:, 1] * d[:, 0]) / den
            sp = (w[:, 0] * u[1] - w[:, 1] * u[0]) / den
        ok = np.isfinite(t) & np.isfinite(sp)
        t, sl = t[ok], sp[ok] * L[ok]
        conds = np.stack([t, arena.reach - t, sl, L[ok] - sl])  # each >= 0 (t > 0) for a hit
        hit = (conds >= 0).all(0)
        margin_hit = np.abs(conds).min(0)                   # a hit flips when any condition does
        # a miss flips when all violated ones do
        margin_miss = np.where(conds < 0, -conds, 0).max(0)
        m = np.where(hit, margin_hit, margin_miss)
        if m.size:
            best = min(best, float(m.min()))
        th_ = np.sort(t[hit])
        if th_.size > 1:
            best = min(best, float(th_[1] - th_[0]))
    return best


def collision_flip_explained(arena64: RaycastArena, x, y, th, action: int) -> bool:
    """Whether the float64 torch flag of ``action`` changes within the 1e-6 box around the pose."""
    e_xy, e_th = REL * arena64.size, REL
    grid = [(i, j, m) for i in (-1, 0, 1) for j in (-1, 0, 1) for m in (-1, 0, 1)]
    st = arena64.make_state([x + i * e_xy for i, _, _ in grid], [y + j * e_xy for _, j, _ in grid],
                            [th + m * e_th for _, _, m in grid])
    flags = arena64._outcomes_torch(st)[:, action]
    return bool(flags.any()) and not bool(flags.all())


def check_sensors(arena64, poses, e_t, e_c, bits_t, bits_c, rtol, atol, clear=None) -> int:
    """Compare energies and bits of the two paths; report explained flips, fail on others.

    ``clear`` (B,) bool marks poses where the robot is clear of the walls (all, by default); on the
    others (robot overlapping a wall, which the arena never lets happen) a sensor can sit within
    ~1e-3 cm of a wall's line, where E ~ 1/h is ill-conditioned in float32 (torch float32 itself is
    then ~1e-5 off float64): energy differences up to 10 x rtol are accepted there, and reported."""
    bad_e = ~torch.isclose(e_c.double(), e_t.double(), rtol=rtol, atol=atol)
    bad_b = bits_c != bits_t
    e64 = arena64._energy_torch(arena64.make_state(*zip(*poses)))
    flips = 0
    for b, k in torch.nonzero(bad_e | bad_b).tolist():
        x, y, th = poses[b]
        if bad_e[b, k] and clear is not None and not clear[b] and torch.isclose(
                e_c[b, k].double(), e_t[b, k].double(), rtol=10 * rtol, atol=atol):
            report(f"overlapping pose {fmt(poses[b])} sensor {k}: energy torch "
                   f"{e_t[b, k].item():.9g} vs C {e_c[b, k].item():.9g} (float64 "
                   f"{e64[b, k].item():.9g}): ill-conditioned in float32")
            bad_e[b, k] = False
            if not bad_b[b, k]:
                flips += 1
                continue
        if bad_e[b, k]:
            m = ray_margin(arena64, x, y, th, k)
            assert m <= REL * arena64.size, (
                f"pose {fmt(poses[b])} sensor {k}: energy torch {e_t[b, k].item():.9g} vs C "
                f"{e_c[b, k].item():.9g} and no ray decision within {REL * arena64.size:g} cm "
                f"(nearest {m:.3g} cm)")
            report(f"pose {fmt(poses[b])} sensor {k}: energy torch {e_t[b, k].item():.9g} vs C "
                   f"{e_c[b, k].item():.9g}, a ray decision {m:.3g} cm from flipping")
        elif bad_b[b, k]:
            gap = abs(e64[b, k].item() - arena64.threshold)
            assert gap <= REL, (f"pose {fmt(poses[b])} sensor {k}: bit torch {bits_t[b, k].item()} "
                                f"vs C {bits_c[b, k].item()} with float64 energy {gap:.3g} from "
                                "the threshold")
            report(f"pose {fmt(poses[b])} sensor {k}: bit flip, float64 energy "
                   f"{e64[b, k].item():.12g} ({gap:.3g} from the threshold)")
        flips += 1
    return flips


def check_outcomes(arena64, poses, out_t, out_c) -> int:
    flips = 0
    for b, a in torch.nonzero(out_t != out_c).tolist():
        assert collision_flip_explained(arena64, *poses[b], a), (
            f"pose {fmt(poses[b])} action {a}: collision torch {out_t[b, a].item()} vs C "
            f"{out_c[b, a].item()}, robust in float64 within {REL * arena64.size:g} cm / {REL:g} "
            "rad")
        report(f"pose {fmt(poses[b])} action {a}: collision flag flip, float64 decision changes "
               f"within {REL * arena64.size:g} cm / {REL:g} rad")
        flips += 1
    return flips


# ----------------------------------------------------------------------------- tests
TOL = {torch.float32: (1e-5, 1e-7), torch.float64: (1e-9, 1e-12)}


@pytest.fixture(scope="module")
def paper64():
    return RaycastArena("paper", dtype=torch.float64, backend="torch")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", ["paper", "open", "field"])
def test_energies_bits_and_flags_equal_torch_on_random_poses(dtype, layout, paper64):
    at = RaycastArena(layout, dtype=dtype, backend="torch")
    ac = RaycastArena(layout, dtype=dtype, backend="c")
    a64 = paper64 if layout == "paper" else RaycastArena(layout, dtype=torch.float64,
                                                         backend="torch")
    assert ac.backend == "c" and at.backend == "torch"
    poses = random_clear_poses(a64, 1000, seed=11) + near_wall_poses(a64, 500, seed=12)
    clear = torch.tensor([wholly_clear(a64, *p) for p in poses])
    assert clear[:1000].all() and not clear.all()
    st = at.make_state(*zip(*poses))
    e_t, e_c = at.energy(st), ac.energy(st)
    assert e_c.dtype == dtype and e_c.shape == (len(poses), 5)
    assert (e_t > 0).sum() > 2000  # the poses do see walls
    bits_t, bits_c = at.sense(st), ac.sense(st)
    assert bits_c.dtype == torch.bool and bits_t.sum() > 500
    rtol, atol = TOL[dtype]
    flips = check_sensors(a64, poses, e_t, e_c, bits_t, bits_c, rtol, atol, clear)
    out_t, out_c = at.outcomes(st), ac.outcomes(st)
    assert out_c.dtype == torch.bool and out_c.shape == (len(poses), 3)
    assert 0.05 < out_t.float().mean() < 0.95  # both outcomes are common among these poses
    flips += check_outcomes(a64, poses, out_t, out_c)
    rel = (e_t - e_c).abs() / e_t.abs().clamp(min=1e-3)
    print(f"{layout} {dtype}: {len(poses)} poses ({int(clear.sum())} clear), {flips} reported "
          f"rounding flips, max relative energy difference {rel[clear].max().item():.3g} (clear "
          f"poses), {rel[~clear].max().item():.3g} (overlapping), collision flags differing: "
          f"{int((out_t != out_c).sum())}, bits differing: {int((bits_t != bits_c).sum())}")
    # step from every pose with every action: flags, poses, counters, sensors at the new pose
    for a in range(3):
        act = torch.full((len(poses),), a, dtype=torch.long)
        s_t, col_t, n_t = at.step(st, act)
        s_c, col_c, n_c = ac.step(st, act)
        ok = ~(out_t[:, a] ^ out_c[:, a])  # agents whose flag agreed (all, unless reported above)
        assert torch.equal(col_c[ok], col_t[ok]) and torch.equal(col_c, out_c[:, a])
        assert torch.equal(n_c.heading[ok], n_t.heading[ok])  # no sin / cos in the heading: exact
        xy_tol = 1e-4 if dtype == torch.float32 else 1e-9
        assert (n_c.x - n_t.x)[ok].abs().max() <= xy_tol and (n_c.y
                                                              - n_t.y)[ok].abs().max() <= xy_tol
        assert torch.equal(n_c.distance[ok], n_t.distance[ok]) and n_c.distance.dtype == dtype
        assert torch.equal(n_c.n_forward[ok], n_t.n_forward[ok]) and torch.equal(n_c.n_moves,
                                                                                 n_t.n_moves)
        moved = [tuple(p) for p in n_c.poses()[ok].tolist()]
        # the torch sensors at the C path's new pose (the poses may differ by float32 rounding)
        check_sensors(a64, moved, at.energy(n_c)[ok], ac.energy(n_c)[ok], at.sense(n_c)[ok],
                      s_c[ok], rtol, atol,
                      clear[ok])
        assert torch.equal(s_c, ac.sense(n_c))  # step's sensors are sense() at the new pose


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", ["paper", "open", "field"])
def test_random_action_sequences_give_identical_trajectories(dtype, layout):
    """300 agents (200 random clear starts, 100 at the layout start) x 120 random moves, a
    colliding agent restarting at its own start; both paths decide from their own outcomes."""
    at = RaycastArena(layout, dtype=dtype, backend="torch")
    ac = RaycastArena(layout, dtype=dtype, backend="c")
    a64 = RaycastArena(layout, dtype=torch.float64, backend="torch")
    starts = random_clear_poses(a64, 200, seed=21) + [a64.start_pose] * 100
    B, T = len(starts), 120
    start = at.make_state(*zip(*starts))
    g = torch.Generator().manual_seed(5)
    acts = torch.randint(0, 3, (T, B), generator=g)
    dodge = torch.rand((T, B), generator=g) < 0.85  # mostly avoid a predicted collision
    s_t, s_c = start, start
    live = torch.ones(B, dtype=torch.bool)  # agents not dropped after a reported flip
    xy_tol = 1e-3 if dtype == torch.float32 else 1e-9
    n_col = n_fwd = 0
    for t in range(T):
        o_t, o_c = at.outcomes(s_t), ac.outcomes(s_c)
        for b, a in torch.nonzero((o_t != o_c) & live[:, None]).tolist():
            pose = tuple(s_t.poses()[b].tolist())
            assert collision_flip_explained(a64, *pose,
                                            a), f"move {t} agent {b} pose {fmt(pose)}: flags differ"
            report(f"trajectory move {t} agent {b} pose {fmt(pose)} action {a}: collision flag "
                   "flip")
            live[b] = False
        a_t = torch.where(o_t.gather(1, acts[t][:, None])[:, 0] & dodge[t], (acts[t] + 1) % 3,
                          acts[t])
        a_c = torch.where(o_c.gather(1, acts[t][:, None])[:, 0] & dodge[t], (acts[t] + 1) % 3,
                          acts[t])
        sen_t, col_t, n_t = at.step(s_t, a_t, outcomes=o_t)
        sen_c, col_c, n_c = ac.step(s_c, a_c, outcomes=o_c)
        for b, k in torch.nonzero((sen_t != sen_c) & live[:, None]).tolist():
            e64 = a64._energy_torch(a64.make_state(n_t.x[b:b + 1].double(), n_t.y[b:b + 1].double(),
                                                   n_t.heading[b:b + 1].double()))[0, k].item()
            assert (abs(e64 - a64.threshold) <= REL
                    or ray_margin(a64, *n_t.poses()[b].tolist(), k) <= REL * a64.size), (
                f"move {t} agent {b}: sensor {k} differs, float64 energy {e64}")
            report(f"trajectory move {t} agent {b} sensor {k}: bit flip at float64 energy "
                   f"{e64:.12g}")
            live[b] = False
        L = live
        assert torch.equal(a_t[L], a_c[L]) and torch.equal(col_t[L], col_c[L])
        assert torch.equal(n_t.heading[L], n_c.heading[L])
        assert (n_t.x - n_c.x)[L].abs().max() <= xy_tol and (n_t.y - n_c.y)[L].abs().max() <= xy_tol
        assert torch.allclose(n_t.distance[L], n_c.distance[L],
                              rtol=1e-6 if dtype == torch.float32 else 1e-12)
        assert torch.equal(n_t.n_forward[L], n_c.n_forward[L])
        assert torch.equal(n_t.n_moves[L], n_c.n_moves[L])
        n_col += int(col_t[L].sum())
        n_fwd += int(((a_t == 0) & ~col_t)[L].sum())
        s_t = n_t.where(col_t, start)
        s_c = n_c.where(col_c, start)
    assert n_col > 100 and n_fwd > 1000  # the sequences do move and collide
    assert int(live.sum()) >= B - 5
    print(f"{layout} {dtype}: {B} sequences x {T} moves, {n_col} collisions, {n_fwd} forward "
          f"moves, {B - int(live.sum())} dropped after reported flips")


def test_step_without_outcomes_and_bad_input():
    ac = RaycastArena(backend="c")
    poses = random_clear_poses(RaycastArena(dtype=torch.float64, backend="torch"), 200, seed=31)
    st = ac.make_state(*zip(*poses))
    act = torch.randint(0, 3, (200,), generator=torch.Generator().manual_seed(0))
    r1 = ac.step(st, act)
    r2 = ac.step(st, act, outcomes=ac.outcomes(st))
    r3 = ac.step(st, act.int())  # any integer dtype
    for u, v, w in zip(r1[:2] + tuple(vars(r1[2]).values()), r2[:2] + tuple(vars(r2[2]).values()),
                       r3[:2] + tuple(vars(r3[2]).values())):
        assert torch.equal(u, v) and torch.equal(u, w)
    with pytest.raises(ValueError, match="unknown action 3"):
        ac.step(st, torch.where(act == 1, 3, act))
    with pytest.raises(ValueError, match="integer tensor"):
        ac.step(st, act.float())
    with pytest.raises(ValueError, match="outcomes must be"):
        ac.step(st, act, outcomes=torch.zeros(200, 2, dtype=torch.bool))
    # non-contiguous and other-dtype state tensors take the same path and give the same answer
    xs = torch.stack([st.x, st.x], 1)[:, 0]
    assert not xs.is_contiguous()
    st2 = st.replace(x=xs, heading=st.heading.double())
    assert torch.equal(ac.outcomes(st2), ac.outcomes(st))
    assert torch.equal(ac.sense(st2), ac.sense(st))
    with pytest.raises(ValueError, match="backend must be one of"):
        RaycastArena(backend="cuda")
    # picklable (the kernel is rebuilt), same answers
    import pickle

    back = pickle.loads(pickle.dumps(ac))
    assert back.backend == "c" and torch.equal(back.outcomes(st), ac.outcomes(st))
    assert pickle.loads(pickle.dumps(RaycastArena(backend="torch"))).backend == "torch"


def test_auto_falls_back_to_torch_with_one_warning(monkeypatch):
    import zltorch.arena.backend as backend
    import zltorch.kernels.arena_kernel as ak

    monkeypatch.setattr(ak, "unavailable_reason", lambda: "no compiler (test)")
    monkeypatch.setattr(backend, "_warned_fallback", False)
    with pytest.warns(RuntimeWarning, match="no compiler"):
        a = RaycastArena()
    assert a.backend == "torch"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert RaycastArena().backend == "torch"  # only one warning
    with pytest.raises(RuntimeError, match="not available"):
        RaycastArena(backend="c")
