"""Tests of the arenas (Gutnisky & Zanutto 2004, §4.1-4.2, Table 1, Figs 2-5).

The batched raycast is checked against ``reference_energy`` (zltorch/reference.py), a plain-loop
transcription of the same ray-fan integral written independently of the batched code (agents,
cones, rays and segments each a Python loop); collisions against an independent end-pose overlap
check (``wholly_clear``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from zltorch.arena import GridArena, RaycastArena, draw_arena, free_path, raw_code
from zltorch.arena.layout import parse_layout
from zltorch.reference import (
    point_in_polygon,
    random_clear_poses,
    reference_energy,
    robot_square,
    segments_cross,
    wholly_clear,
)

torch.set_num_threads(1)


def single_wall_arena(wall, size=100.0, start=(50.0, 50.0, 90.0), **kw) -> RaycastArena:
    lay = parse_layout({"name": "test", "size": size,
                        "start": {"x": start[0], "y": start[1], "heading_deg": start[2]},
                        "obstacles": [], "labyrinth": [wall] if wall else []})
    return RaycastArena(lay, **kw)


# ----------------------------------------------------------------------------- raycast
@pytest.fixture(scope="module")
def paper64():
    return RaycastArena("paper", dtype=torch.float64)


def test_batched_raycast_equals_plain_loop_reference(paper64):
    poses = random_clear_poses(paper64, 1000, seed=1)
    st_ = paper64.make_state(*zip(*poses))
    fast = paper64.energy(st_).numpy()
    slow = reference_energy(paper64, poses)
    assert (slow > 0).sum() > 500  # the poses do see walls
    np.testing.assert_allclose(fast, slow, rtol=1e-5, atol=1e-5)
    # float32 (the default) gives the same bits away from the threshold
    f32 = RaycastArena("paper")
    e32 = f32.energy(f32.make_state(*zip(*poses))).numpy()
    np.testing.assert_allclose(e32, slow, rtol=1e-3, atol=1e-4)
    far = np.abs(slow - f32.threshold) > 1e-3
    assert ((e32 > f32.threshold) == (slow > f32.threshold))[far].all()


def test_detection_distance_and_open_space():
    arena = RaycastArena()
    d = arena.detection_distance
    assert 9.3 < d < 9.8  # docs/arena.md: a wall head-on is detected from 9.5 cm
    # A wall facing the front sensors 9.0 cm ahead of the front edge: the three front sensors fire.
    near = single_wall_arena([0, 50 + 5 + 9.0, 100, 50 + 5 + 9.0])
    bits = near.sense(near.reset(1))[0].tolist()
    assert bits == [False, True, True, True, False]
    # 10.5 cm ahead (beyond the 10 cm reach): nothing.
    far = single_wall_arena([0, 50 + 5 + 10.5, 100, 50 + 5 + 10.5])
    assert not far.sense(far.reset(1)).any()
    assert far.energy(far.reset(1)).abs().max() == 0
    # A wall 6 cm to the left of the robot's left side: only the left-facing sensor fires.
    left = single_wall_arena([50 - 5 - 6.0, 0, 50 - 5 - 6.0, 100])
    assert left.sense(left.reset(1))[0].tolist() == [True, False, False, False, False]
    # Open space: all zero.
    empty = single_wall_arena(None)
    assert not empty.sense(empty.reset(3)).any()


def test_energy_is_the_inverse_square_integral():
    # Head-on infinite wall at D inside the full cone: ∫ds/d² = (π/3) / D exactly; midpoint rule in
    # θ is exact here because each ray adds dθ / D.
    arena = single_wall_arena([0, 50 + 5 + 7.0, 100, 50 + 5 + 7.0], n_rays=12)
    e = arena.energy(arena.reset(1))[0, 2].item()
    assert e == pytest.approx(arena.energy_scale * (math.pi / 3) / 7.0, rel=1e-5)


# ----------------------------------------------------------------------------- moves
def test_turns_and_forward_move_the_centre_as_stated():
    arena = single_wall_arena(None)
    s = arena.reset(3)
    _, col, s2 = arena.step(s, torch.tensor([0, 1, 2]))
    assert not col.any()
    dx, dy = (s2.x - 50).tolist(), (s2.y - 50).tolist()
    r = arena.turning_radius
    assert dx[0] == pytest.approx(0, abs=1e-5)
    assert dy[0] == pytest.approx(arena.step_length, abs=1e-5)
    # Left turn: rotation of 45° about the pivot 5 cm to the left: centre to (-r(1-cos45), r sin45).
    assert (dx[1], dy[1]) == pytest.approx((-r * (1 - math.cos(math.pi / 4)),
                                            r * math.sin(math.pi / 4)), abs=1e-5)
    assert (dx[2], dy[2]) == pytest.approx((r * (1 - math.cos(math.pi / 4)),
                                            r * math.sin(math.pi / 4)), abs=1e-5)
    # 3.83 cm
    assert math.hypot(dx[1], dy[1]) == pytest.approx(2 * r * math.sin(math.pi / 8), abs=1e-5)
    assert s2.heading.tolist() == pytest.approx([math.pi / 2, 3 * math.pi / 4, math.pi / 4],
                                                abs=1e-6)
    assert s2.n_forward.tolist() == [1, 0, 0]
    assert s2.distance.tolist() == pytest.approx([arena.step_length, r * math.pi / 4,
                                                  r * math.pi / 4], abs=1e-5)
    # Eight left turns come back to the start (same pivot every time).
    s = arena.reset(1)
    for _ in range(8):
        _, _, s = arena.step(s, torch.tensor([1]))
    assert (s.x.item(), s.y.item()) == pytest.approx((50, 50), abs=1e-4)


def test_collision_during_a_turn_is_caught_even_when_the_end_pose_is_clear():
    # A 0.2 cm sliver that the front-right corner sweeps through at mid-turn (49° about the pivot)
    # but that neither the start nor the end square touches.
    px, py, u = 45.0, 50.0, (math.cos(math.radians(49)), math.sin(math.radians(49)))
    wall = [px + 10.9 * u[0], py + 10.9 * u[1], px + 11.1 * u[0], py + 11.1 * u[1]]
    arena = single_wall_arena(wall, dtype=torch.float64)
    s = arena.reset(1)
    _, _, end = single_wall_arena(None, dtype=torch.float64).step(arena.reset(2),
                                                                  torch.tensor([1, 2]))
    assert wholly_clear(arena, 50.0, 50.0, math.pi / 2)
    assert wholly_clear(arena, end.x[0].item(), end.y[0].item(), end.heading[0].item())
    # right turn ends on it
    assert not wholly_clear(arena, end.x[1].item(), end.y[1].item(), end.heading[1].item())
    assert arena.outcomes(s)[0].tolist() == [False, True, True]
    _, col, after = arena.step(s, torch.tensor([1]))
    assert col.item()
    assert (after.x.item(), after.y.item(), after.heading.item()) == (50.0, 50.0, math.pi / 2)


def test_forward_collision_with_a_wall_touching_at_the_end():
    # exactly one step ahead of the front edge
    arena = single_wall_arena([0, 55 + 3.0, 100, 55 + 3.0])
    assert arena.outcomes(arena.reset(1))[0, 0].item()
    arena = single_wall_arena([0, 55 + 3.01, 100, 55 + 3.01])
    assert not arena.outcomes(arena.reset(1))[0, 0].item()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    actions=st.lists(st.integers(0, 2), min_size=1, max_size=60),
    start=st.integers(0, 63),
)
def test_robot_is_collided_or_wholly_clear_never_inside(actions, start):
    arena = RaycastArena("paper", dtype=torch.float64)
    poses = random_clear_poses(arena, 1, seed=start)
    s = arena.make_state(*zip(*poses))
    for a in actions:
        out = arena.outcomes(s)
        _, col, s = arena.step(s, torch.tensor([a]))
        assert col.item() == out[0, a].item()  # step reports what outcomes predicted
        assert wholly_clear(arena, s.x.item(), s.y.item(), s.heading.item())
        if col.item():
            break


# ----------------------------------------------------------------------------- policies
def freepath_policy(sensors: torch.Tensor, g: torch.Generator,
                    p_turn: float = 0.02) -> torch.Tensor:
    """Follow the free path; where nothing is detected go forward, turning at random with
    probability ``p_turn``; boxed in (code 3 with obstacles seen) turn left."""
    code, raw = free_path(sensors), raw_code(sensors)
    u = torch.rand(code.shape, generator=g)
    wander = torch.where(u < p_turn / 2, 1, torch.where(u < p_turn, 2, 0))
    return torch.where(code < 3, code, torch.where(raw == 0, wander, 1))


def run_policy(arena, policy, n_agents=50, n_moves=400, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = arena.reset(n_agents)
    sensors = arena.sense(s)
    first = torch.full((n_agents,), n_moves)
    alive = torch.ones(n_agents, dtype=torch.bool)
    for t in range(n_moves):
        sensors, col, s = arena.step(s, policy(sensors, g))
        first[col & alive] = t
        alive &= ~col
        if not alive.any():
            break
    return alive, first, s


@pytest.mark.parametrize("layout", ["paper", "open"])
def test_freepath_policy_survives_and_random_policy_collides_early(layout):
    arena = RaycastArena(layout)
    alive, _, s = run_policy(arena, freepath_policy)
    assert alive.float().mean() >= 0.6  # measured 0.78 in both layouts (B=100)
    assert (s.n_forward[alive].float() / s.n_moves[alive]).mean() > 0.5  # it moves, not spins
    alive_r, first_r, _ = run_policy(
        arena, lambda x, g: torch.randint(0, 3, (x.shape[0],), generator=g))
    assert not alive_r.any() and first_r.float().median() <= 20
    # The deterministic free-path follower is a collision-free policy from the start (Fig. 9).
    alive_d, _, _ = run_policy(arena, lambda x, g: freepath_policy(x, g, 0.0), n_agents=1)
    assert alive_d.all()


def test_spinning_in_place_collides_from_paper_start_not_from_open_start():
    for layout, expect in (("paper", True), ("open", False)):
        arena = RaycastArena(layout)
        alive, _, _ = run_policy(arena, lambda x, g: torch.ones(x.shape[0], dtype=torch.long),
                                 n_agents=1, n_moves=16)
        assert (not alive.item()) == expect


# ---------------------------------------------------------------------------- the validation layout
def test_field_layout_loads_by_name_and_its_start_is_free():
    """``field`` (docs/arena.md): a layout made for validation on a layout no search has seen."""
    arena = RaycastArena("field")
    assert arena.name == "field" and "issue 9" in arena.layout.description
    x, y, th = arena.start_pose
    assert (x, y) == (150.0, 86.0) and math.isclose(th, 3 * math.pi / 4)  # heading north-west
    for other in ("paper", "open"):  # a different obstacle field and a different start
        o = RaycastArena(other)
        assert o.layout.obstacles != arena.layout.obstacles
        assert o.layout.labyrinth != arena.layout.labyrinth
        assert o.start_pose != arena.start_pose
    # Free and not touching: the square grown by 1 cm on every side is still wholly clear.
    assert wholly_clear(arena, x, y, th)
    grown = robot_square(x, y, th, arena.robot_size / 2 + 1.0)
    for ax, ay, bx, by in arena.segments.tolist():
        assert not any(segments_cross((ax, ay), (bx, by), grown[i], grown[(i + 1) % 4])
                       for i in range(4))
        assert not point_in_polygon(grown, (ax, ay)) and not point_in_polygon(grown, (bx, by))
    s = arena.reset(1)
    assert not arena.outcomes(s).any()  # all three moves possible from the start
    # Only the right-facing sensor sees the diagonal wall beside the start: free path ahead.
    assert arena.sense(s)[0].tolist() == [False, False, False, False, True]
    assert free_path(arena.sense(s)).item() == 0


def test_field_going_forward_forever_collides():
    arena = RaycastArena("field")
    s = arena.reset(1)
    for t in range(1, 61):
        _, col, s = arena.step(s, torch.zeros(1, dtype=torch.long))
        if col.item():
            break
    # the pillar at (44-60, 150-176) cm, in the arena's geometry exactly
    assert col.item() and t == 40
    assert s.n_forward.item() == 39


def test_field_spinning_right_collides_at_the_start_spinning_left_does_not():
    arena = RaycastArena("field")
    for action, collides in ((2, True), (1, False)):
        alive, _, _ = run_policy(arena,
                                 lambda x, g, a=action: torch.full((x.shape[0],), a,
                                                                   dtype=torch.long),
                                 n_agents=1, n_moves=16)
        assert (not alive.item()) == collides


def test_field_has_a_collision_free_policy():
    arena = RaycastArena("field")
    # free-path follower, random 45° turn with p = 0.02 when nothing is seen: measured 0.58-0.80
    # survived 400 moves over seeds 0-9 (B = 50; 0.68 with seed 0), forward fraction 0.94
    alive, _, s = run_policy(arena, freepath_policy, n_agents=50, n_moves=400, seed=0)
    assert alive.float().mean() >= 0.4
    assert (s.n_forward[alive].float() / s.n_moves[alive]).mean() > 0.8
    # the deterministic follower (forward whenever nothing is seen) survives 400 moves
    # (ceiling.py: 1.00)
    alive_d, _, s_d = run_policy(arena, lambda x, g: freepath_policy(x, g, 0.0), n_agents=1)
    assert alive_d.all() and s_d.distance.item() > 1000
    # uniform random actions collide early (measured median first collision: move 11)
    alive_r, first_r, _ = run_policy(
        arena, lambda x, g: torch.randint(0, 3, (x.shape[0],), generator=g))
    assert not alive_r.any() and first_r.float().median() <= 30


# ----------------------------------------------------------------------------- interface
def test_reset_where_restarts_only_masked_agents():
    arena = RaycastArena()
    s = arena.reset(3)
    _, _, s = arena.step(s, torch.tensor([0, 1, 0]))
    r = arena.reset(3, state=s, where=torch.tensor([False, True, False]))
    start = arena.reset(1)
    assert r.x[1] == start.x[0] and r.y[1] == start.y[0] and r.n_moves[1] == 0
    assert r.x[0] == s.x[0] and r.n_moves[0] == 1 and r.distance[2] == s.distance[2]


@pytest.mark.parametrize("make", [RaycastArena, GridArena])
def test_same_controller_runs_in_both_arenas(make):
    arena = make()
    alive, first, s = run_policy(arena, freepath_policy, n_agents=8, n_moves=50)
    assert s.x.shape == (8,) and s.distance.shape == (8,) and s.n_forward.dtype == torch.long
    sensors = arena.sense(s)
    assert sensors.dtype == torch.bool and sensors.shape == (8, 5)
    out = arena.outcomes(s)
    assert out.dtype == torch.bool and out.shape == (8, 3)


def test_grid_arena_cells():
    arena = GridArena()
    s = arena.reset(1)
    # Start cell: left wall adjacent (left-facing and front-left read 1), open ahead.
    assert arena.sense(s)[0].tolist() == [True, True, False, False, False]
    _, col, s2 = arena.step(s, torch.tensor([0]))
    assert not col.item() and (s2.x.item(), s2.y.item()) == (s.x.item(), s.y.item() + 1)
    # Turning never collides; walking north up the corridor eventually hits the wall.
    s = arena.reset(1)
    for _ in range(30):
        _, col, s = arena.step(s, torch.tensor([0]))
        if col.item():
            break
    assert col.item() and arena.sense(s)[0, 2].item()  # front-centre saw it
    assert not arena.outcomes(s)[0, 1:].any()


# ----------------------------------------------------------------------------- bad input
def test_bad_input_is_a_value_error(tmp_path):
    arena = RaycastArena()
    s = arena.reset(2)
    with pytest.raises(ValueError, match="unknown action 3"):
        arena.step(s, torch.tensor([0, 3]))
    with pytest.raises(ValueError, match=r"actions must have shape \(2,\)"):
        arena.step(s, torch.tensor([0, 1, 2]))
    with pytest.raises(ValueError, match="actions must have shape"):
        arena.step(s, torch.zeros(2, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="integer tensor"):
        arena.step(s, torch.zeros(2))
    with pytest.raises(ValueError, match=r"where must be a bool tensor of shape \(2,\)"):
        arena.reset(2, state=s, where=torch.tensor([True]))
    with pytest.raises(ValueError, match=r"sensors must have shape \(B, 5\)"):
        free_path(torch.zeros(4, 3, dtype=torch.bool))
    bad_map = tmp_path / "nostart.txt"
    bad_map.write_text("####\n#..#\n####\n")
    with pytest.raises(ValueError, match="no free start cell"):
        GridArena(bad_map)
    with pytest.raises(ValueError, match="unknown action"):
        GridArena().step(GridArena().reset(1), torch.tensor([-1]))
    bad = tmp_path / "bad.json"
    bad.write_text('{"size": 200, "start": {"x": 100, "y": 100, "heading_deg": 90}, '
                   '"obstacles": [], "labyrinth": [[0, 0, 50]]}')
    with pytest.raises(ValueError, match=r"labyrinth segment 0: expected \[x1, y1, x2, y2\]"):
        RaycastArena(bad)
    with pytest.raises(ValueError, match="unknown layout 'nope'"):
        RaycastArena("nope")
    with pytest.raises(ValueError, match="touches a wall"):
        single_wall_arena([0, 52, 100, 52])


def test_draw_arena_writes_png(tmp_path):
    arena = RaycastArena()
    _, _, s = run_policy(arena, freepath_policy, n_agents=1, n_moves=20)
    route = np.array([[188, 30, math.pi / 2], [s.x.item(), s.y.item(), s.heading.item()]])
    p = draw_arena(arena, [route], path=tmp_path / "a.png", title="t")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = draw_arena(GridArena(), [np.array([[19, 4], [19, 8]])], path=tmp_path / "g.png")
    assert p.exists()
    with pytest.raises(ValueError, match="route 0"):
        draw_arena(arena, [np.zeros((3, 4))], path=tmp_path / "x.png")
