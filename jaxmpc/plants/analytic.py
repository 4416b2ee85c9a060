"""The analytic arm as a `Plant`: the exact sampled kinematics plus an additive disturbance.

`step(x, u, w, params) = arm.exact_step(x, u) + w`, with `w: (5,)` added to the whole state
(the paper's `x(t+1) = f(x(t), u(t)) + w(t)`). The state is the controller's state.
"""

from ..arm.model import NU, NX, ArmParams, exact_step, paper_params
from ..plant import Plant, additive_plant


def analytic_arm_plant(delta: float, params: ArmParams | None = None) -> Plant:
    """The exact arm at sampling interval `delta` (default parameters: the paper's links)."""
    return additive_plant(exact_step(delta), NX, NU, paper_params() if params is None else params)
