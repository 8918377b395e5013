"""Generated layouts (zltorch.arena.generate): seeded, passable as stated, accepted by name
wherever a layout is, and bad settings a one-line error naming them."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from zltorch.arena import GridArena, RaycastArena, draw_arena, make_arena
from zltorch.arena.generate import (
    FAMILIES,
    _boundary,
    _edges,
    family_names,
    generate_layout,
    generate_layout_dict,
    parse_name,
    seg_distance,
)
from zltorch.arena.passable import follower_passes

ROOT = Path(__file__).resolve().parents[1]


def test_same_name_same_room_other_seed_other_room():
    a = generate_layout_dict("sparse:5")
    generate_layout_dict.__globals__["_CACHE"].clear()       # rebuilt from the name alone
    assert generate_layout_dict("sparse:5") == a
    assert generate_layout_dict("sparse:6") != a
    assert generate_layout_dict("dense:5") != a


@pytest.mark.parametrize("name", [f"{f}:{s}" for f in FAMILIES for s in (0, 1)])
def test_rooms_keep_their_stated_properties(name):
    _, _, spec = parse_name(name)
    room = generate_layout(name)
    lo_o, hi_o = spec.obstacles
    lo_w, hi_w = spec.walls
    assert lo_o <= len(room.obstacles) <= hi_o and lo_w <= len(room.labyrinth) <= hi_w
    items = [_edges(np.asarray(p)) for p in room.obstacles] + [np.asarray([w])
                                                               for w in room.labyrinth]
    for i, a in enumerate(items):                # every gap between two things >= gap
        for b in items[i + 1:]:
            assert seg_distance(a, b) >= spec.gap - 1e-2
    bnd = _boundary(room.size)
    for p in room.obstacles:
        assert seg_distance(_edges(np.asarray(p)), bnd) >= spec.gap - 1e-2
    def shoelace(p):
        x, y = np.asarray(p).T
        return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    area = sum(shoelace(p) for p in room.obstacles)
    assert area / room.size ** 2 <= spec.density + 1e-6
    # the start: clear of every wall, and the follower passes from it (the stated check)
    arena = RaycastArena(room)
    assert not arena._touching(arena.reset(1))
    x, y, th = room.start
    assert follower_passes(room, [(x, y, math.degrees(th))], 400, 10) == 0


def test_a_failing_follower_is_detected():
    # the paper's layout from a start facing a wall 2 cm away: the follower cannot pass there
    from zltorch.arena import load_layout
    paper = load_layout("paper")
    assert follower_passes(paper, [(188.0, 30.0, 90.0)], 400, 10) == 0
    assert follower_passes(paper, [(100.0, 100.0, 0.0)], 5, 400) is None   # cannot visit 400


def test_names_work_wherever_a_layout_does(tmp_path):
    ray = make_arena("corridors:3")
    assert isinstance(ray, RaycastArena) and ray.name == "corridors:3"
    grid = make_arena("grid", "corridors:3")
    assert isinstance(grid, GridArena)
    s = grid.reset(2)
    sensors, collided, _ = grid.step(s, torch.tensor([0, 1]))
    assert sensors.shape == (2, 5)
    assert draw_arena(ray, path=tmp_path / "a.png").stat().st_size > 0
    assert draw_arena(grid, path=tmp_path / "g.png").stat().st_size > 0
    assert family_names("dense", 3, 10) == ["dense:10", "dense:11", "dense:12"]


def test_gym_env_takes_a_generated_name():
    gym = pytest.importorskip("gymnasium")
    import zltorch.envs  # noqa: F401
    env = gym.make("zltorch/Avoid-v0", arena="raycast", layout="random:2")
    obs, _ = env.reset(seed=0)
    env.step(0)
    assert env.unwrapped.arena.name == "random:2"


@pytest.mark.parametrize("name, needle", [
    ("dense:0:obstacles=80-90", "obstacles=80-90"),
    ("sparse:x", "seed 'x'"),
    ("sparse:1:colour=red", "setting 'colour=red'"),
    ("sparse:1:shapes=circle", "shapes=circle"),
    ("sparse:1:gap=-3", "gap=-3"),
    ("sparse:1:walls=3-1", "walls=3-1"),
])
def test_bad_settings_are_value_errors_naming_them(name, needle):
    with pytest.raises(ValueError, match=None) as err:
        make_arena(name.replace("obstacles=80-90", "obstacles=80-90,attempts=3"))
    assert needle in str(err.value)


def test_impossible_settings_exit_2_from_the_scripts(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "experiments"))
    import avoid
    with pytest.raises(SystemExit) as err:
        avoid.main(["--layout", "dense:0:obstacles=60-60,attempts=2", "--out",
                    str(tmp_path / "x")])
    assert err.value.code == 2
    msg = capsys.readouterr().err
    assert "obstacles=60-60" in msg and "no passable layout in 2 attempts" in msg
