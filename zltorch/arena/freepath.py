"""Sensor preprocessing of Gutnisky & Zanutto (2004), §4.2 and Figure 4.

The agents never see the five IR bits directly (§4.2): a preprocessing layer turns them into one
of three free-path CSs (ahead, left, right) or none, and a context CS (CX) is on all the time. The
figure holding the table is not in the text, so the table is written out here, one row per raw code
``sum(bit_k << k)`` (columns ``0 left-facing, 1 front-left, 2 front-centre, 3 front-right,
4 right-facing``; a bit is 1 when the sensor detects an obstacle).

The reading, row by row (docs/model.md, "The free-path preprocessing", shows the same table):

* a direction is free when its sensors read 0: *ahead* needs the three front sensors clear, *left*
  the left-facing sensor, *right* the right-facing sensor;
* "In the case that no sensor is detecting any obstacle, no signal is provided" (Fig. 4): raw 0 is
  *none*; so is every row where no direction is free (raw 31 among them);
* where several are free a default is given (the paper's grey arrows; it says the choice did not
  matter): *ahead* over a turn; between the two turns, *right* when the front-left sensor fires and
  the front-right one does not, otherwise *left* (turn away from the side that sees the obstacle).

Codes: ``0 = free ahead, 1 = free left, 2 = free right, 3 = none`` (codes 0-2 equal the action that
follows the free path; docs/architecture.md).
"""

from __future__ import annotations

import torch

# FREE_PATH_TABLE[raw] for raw = sum(bit_k << k); bits printed in column order L FL FC FR R.
FREE_PATH_TABLE: tuple[int, ...] = (
    3,  #  0  00000  free: ahead/left/right  nothing detected -> no signal (Fig. 4)
    0,  #  1  10000  free: ahead/right       -> ahead (default)
    2,  #  2  01000  free: left/right        -> right (away from front-left)
    2,  #  3  11000  free: right
    1,  #  4  00100  free: left/right        -> left (default)
    2,  #  5  10100  free: right
    2,  #  6  01100  free: left/right        -> right (away from front-left)
    2,  #  7  11100  free: right
    1,  #  8  00010  free: left/right        -> left (away from front-right)
    2,  #  9  10010  free: right
    1,  # 10  01010  free: left/right        -> left (default)
    2,  # 11  11010  free: right
    1,  # 12  00110  free: left/right        -> left (away from front-right)
    2,  # 13  10110  free: right
    1,  # 14  01110  free: left/right        -> left (default)
    2,  # 15  11110  free: right
    0,  # 16  00001  free: ahead/left        -> ahead (default)
    0,  # 17  10001  free: ahead
    1,  # 18  01001  free: left
    3,  # 19  11001  free: none
    1,  # 20  00101  free: left
    3,  # 21  10101  free: none
    1,  # 22  01101  free: left
    3,  # 23  11101  free: none
    1,  # 24  00011  free: left
    3,  # 25  10011  free: none
    1,  # 26  01011  free: left
    3,  # 27  11011  free: none
    1,  # 28  00111  free: left
    3,  # 29  10111  free: none
    1,  # 30  01111  free: left
    3,  # 31  11111  free: none              everything detected -> no signal
)

AHEAD, LEFT, RIGHT, NONE = 0, 1, 2, 3

_TABLE = torch.tensor(FREE_PATH_TABLE, dtype=torch.long)
_WEIGHTS = torch.tensor([1, 2, 4, 8, 16], dtype=torch.long)


def _check_sensors(sensors: torch.Tensor) -> torch.Tensor:
    if not isinstance(sensors, torch.Tensor):
        raise ValueError(f"sensors must be a (B, 5) bool tensor, got {type(sensors).__name__}")
    if sensors.dim() != 2 or sensors.shape[1] != 5:
        raise ValueError(f"sensors must have shape (B, 5), got {tuple(sensors.shape)}")
    if sensors.dtype != torch.bool:
        if sensors.dtype.is_floating_point or bool(((sensors != 0) & (sensors != 1)).any()):
            raise ValueError(f"sensors must be bool (or 0/1 integers), got dtype {sensors.dtype}")
    return sensors


def raw_code(sensors: torch.Tensor) -> torch.Tensor:
    """The 32-state raw sensor code of §4.4 (32-state Q-learning): ``sum(bit_k << k)``.

    Example: ``raw_code(torch.tensor([[True, False, False, False, True]]))`` -> ``tensor([17])``.
    Shapes: sensors (B, 5) bool -> (B,) long.
    """
    sensors = _check_sensors(sensors)
    return (sensors.long() * _WEIGHTS.to(sensors.device)).sum(dim=1)


def free_path(sensors: torch.Tensor) -> torch.Tensor:
    """Free-path code of §4.2 / Fig. 4: (B, 5) sensor bits -> (B,) long in {0 ahead, 1 left,
    2 right, 3 none}, read from :data:`FREE_PATH_TABLE`."""
    return _TABLE.to(sensors.device)[raw_code(sensors)]


def free_path_cs(
    sensors: torch.Tensor,
    cs_intensity: float = 1.0,
    cx_intensity: float = 0.15,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """The ZL network's CS vector (§4.2): ``[CS_ahead, CS_left, CS_right, CX]``, shape (B, 4).

    The free-path CS (at most one) has intensity ``cs_intensity``; CX is on in every row with
    ``cx_intensity``; a ``none`` row shows CX only.

    Example: sensors with only the left-facing bit set give free path *ahead*:
    ``free_path_cs(torch.tensor([[1, 0, 0, 0, 0]], dtype=torch.bool))`` ->
    ``tensor([[1.0, 0.0, 0.0, 0.15]])``.
    """
    code = free_path(sensors)  # (B,)
    out = torch.zeros(code.shape[0], 4, dtype=dtype, device=code.device)
    rows = torch.arange(code.shape[0], device=code.device)
    has = code < 3
    out[rows[has], code[has]] = cs_intensity
    out[:, 3] = cx_intensity
    return out
