"""The free-path preprocessing of Gutnisky & Zanutto (2004), §4.2 and Fig. 4."""

from __future__ import annotations

import itertools

import torch

from zltorch.arena import FREE_PATH_TABLE, free_path, free_path_cs, raw_code

ALL = torch.tensor(list(itertools.product([0, 1], repeat=5)), dtype=torch.bool).flip(1)  # (32, 5)


def test_raw_code_is_bit_sum_in_column_order():
    assert raw_code(torch.tensor([[True, False, False, False, False]])).item() == 1
    assert raw_code(torch.tensor([[False, False, False, False, True]])).item() == 16
    assert sorted(raw_code(ALL).tolist()) == list(range(32))


def test_table_follows_the_stated_rules():
    assert len(FREE_PATH_TABLE) == 32
    for raw in range(32):
        b = [(raw >> k) & 1 for k in range(5)]
        ahead, left, right = not (b[1] or b[2] or b[3]), not b[0], not b[4]
        code = FREE_PATH_TABLE[raw]
        if raw == 0 or not (ahead or left or right):
            assert code == 3, raw  # nothing or everything detected: no signal (Fig. 4)
        else:
            assert code != 3 and [ahead, left, right][code], raw  # the signal is a free direction
            if ahead:
                assert code == 0, raw  # ahead is the default over the turns
    # Examples users rely on: corridor (both sides seen) -> ahead; wall ahead, left open -> left.
    assert FREE_PATH_TABLE[0b10001] == 0
    assert FREE_PATH_TABLE[0b11110] == 1
    assert FREE_PATH_TABLE[0b01111] == 2
    assert FREE_PATH_TABLE[0b00010] == 2  # front-left only: turn away, right


def test_free_path_and_cs_vector():
    code = free_path(ALL)
    raw = raw_code(ALL)
    assert code.tolist() == [FREE_PATH_TABLE[r] for r in raw.tolist()]
    cs = free_path_cs(ALL, dtype=torch.float64)
    assert cs.dtype == torch.float64 and cs.shape == (32, 4)
    assert torch.all(cs[:, 3] == 0.15)  # CX always on
    for i, c in enumerate(code.tolist()):
        expect = [0.0, 0.0, 0.0]
        if c < 3:
            expect[c] = 1.0
        assert cs[i, :3].tolist() == expect
    assert free_path_cs(ALL[:2], cs_intensity=2.0, cx_intensity=0.3,
                        dtype=torch.float64)[:, 3].tolist() == [0.3, 0.3]


def test_docs_model_table_matches_code():
    """docs/model.md writes the 32-row table out; it must say what the code does."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "model.md").read_text()
    rows = re.findall(r"^\| (\d+) \| ([01 ]+) \| [^|]* \| (\d) ", doc, flags=re.M)
    assert len(rows) == 32
    for raw, bits, code in rows:
        assert int(code) == int(FREE_PATH_TABLE[int(raw)]), f"raw {raw}"
        assert [int(b) for b in bits.split()] == [(int(raw) >> k) & 1 for k in range(5)]
