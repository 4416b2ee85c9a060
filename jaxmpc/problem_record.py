"""What `problem.setup` returns: the `Problem` record, and the value of a bound in it."""

from typing import Any, NamedTuple

import numpy as np

from .bounds import Box, EstimatedBound
from .spec import MPCParams, MPCSpec


class Problem(NamedTuple):
    """What `setup` returns. `spec`, `params`: the MPC problem; `terminal`: the terminal
    taken (`terminal.TERMINALS`); `eta_1`: the disturbance bound; `mismatch`, `eta_H`,
    `curvature`: the bounds used (floats or `(3,)`; `EstimatedBound` where sampled); `label`:
    `"estimated"` if any bound was sampled, else `"given"`; `u_safe: (nu,)`; `box`: the box
    the bounds hold on; `bound`: the `disturbance.DisturbanceBound` `setup` estimated where it
    was given a `delay` (else `None`), which `with_disturbance` checks `eta_1` against."""

    spec: MPCSpec
    params: MPCParams
    terminal: str
    eta_1: float
    mismatch: Any
    eta_H: Any
    curvature: Any
    label: str
    u_safe: np.ndarray
    box: Box
    bound: Any = None


def bound_value(bound) -> np.ndarray:
    """A bound's value (`EstimatedBound.value` where it was sampled) as float64."""
    return np.asarray(bound.value if isinstance(bound, EstimatedBound) else bound, np.float64)
