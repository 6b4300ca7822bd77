"""Cells, the mirrored frame, the action -> target-cell -> target-point rule and the reward.

One definition of each, shared by the agent node, the fast trainer, the sim node and the tools.
The mirrored cell frame (paper section 3.1): cell W-1 is always the target end.

- guiding right (direction = +1): cell w = { x in [w/W, (w+1)/W) }
- guiding left  (direction = -1): cell w = { x in ((W-w-1)/W, (W-w)/W] }

Boundaries are the doubles ``k / W`` (correctly rounded division), so e.g. x = 0.7 with W = 10 is
exactly on a boundary: right -> cell 7, left -> cell 3. x is clipped to [0, 1] first; x = 1 guiding
right and x = 0 guiding left (outside the half-open intervals) belong to the target-end cell W-1.
"""

from __future__ import annotations

import math

from .params import ParameterError, check_direction


def _coordinate(name: str, x: float) -> float:
    """``x`` as a float; ParameterError naming it unless it is a finite number (NaN, inf, a string)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(x, (str, bytes)) or not math.isfinite(v):
        raise ParameterError(f'{name} must be a finite viewport coordinate, got {x!r}')
    return v


def _abs_cell_right(x: float, num_cells: int) -> int:
    """k with k/W <= x < (k+1)/W (x in [0, 1], k clipped to [0, W-1])."""
    k = int(math.floor(x * num_cells))
    k = min(max(k, 0), num_cells - 1)
    if k > 0 and x < k / num_cells:           # x * W rounded up onto the boundary
        k -= 1
    elif k < num_cells - 1 and x >= (k + 1) / num_cells:
        k += 1
    return k


def _abs_cell_left(x: float, num_cells: int) -> int:
    """k with k/W < x <= (k+1)/W (x in [0, 1], k clipped to [0, W-1])."""
    k = int(math.ceil(x * num_cells)) - 1
    k = min(max(k, 0), num_cells - 1)
    if k > 0 and x <= k / num_cells:
        k -= 1
    elif k < num_cells - 1 and x > (k + 1) / num_cells:
        k += 1
    return k


def cell_of(x: float, direction: int, num_cells: int) -> int:
    """Mirrored cell (0..W-1, W-1 = target end) of viewport x for the given guiding direction
    (ParameterError naming x if it is not a finite number)."""
    direction = check_direction(direction)
    x = min(max(_coordinate('x', x), 0.0), 1.0)
    if direction == 1:
        return _abs_cell_right(x, num_cells)
    return num_cells - 1 - _abs_cell_left(x, num_cells)


def cell_centre_x(w: int, direction: int, num_cells: int) -> float:
    """Absolute viewport x of the centre of mirrored cell w."""
    direction = check_direction(direction)
    k = w if direction == 1 else num_cells - 1 - w
    return (k + 0.5) / num_cells


def target_cell(w_virtual: int, dw: int, num_cells: int) -> int:
    """Target cell clip(w_virtual + dw, 0, W-1) (paper section 3.1, Step 1.4)."""
    return min(max(int(w_virtual) + int(dw), 0), num_cells - 1)


def target_point(w_virtual: int, dw: int, y_real: float, direction: int,
                 num_cells: int) -> tuple[float, float, int]:
    """Virtual-fish target point: (centre x of the target cell, y_real), and the target cell."""
    w_t = target_cell(w_virtual, dw, num_cells)
    return cell_centre_x(w_t, direction, num_cells), float(y_real), w_t


def absolute_action(dw: int, direction: int) -> int:
    """Mirrored displacement -> absolute cell displacement (+ = right)."""
    return int(dw) * check_direction(direction)


def mirrored_action(dw_abs: int, direction: int) -> int:
    """Absolute cell displacement (+ = right) -> mirrored displacement (+ = towards the target)."""
    return int(dw_abs) * check_direction(direction)


def reward(x_real: float, direction: int) -> float:
    """r = 2(x - 0.5) guiding right, 2(0.5 - x) guiding left; x clipped to [0, 1] so r in [-1, 1].
    A non-finite x (NaN, inf) is refused with ParameterError, as by :func:`cell_of`."""
    direction = check_direction(direction)
    x = min(max(_coordinate('x_real', x_real), 0.0), 1.0)
    return 2.0 * (x - 0.5) if direction == 1 else 2.0 * (0.5 - x)


def heading_of(dx: float, direction: int) -> int:
    """Heading index of the 'heading' state variant: 1 if the school moved towards the target end
    over the last step (direction * dx > 0), else 0."""
    return 1 if check_direction(direction) * dx > 0.0 else 0
