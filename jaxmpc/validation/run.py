"""Monte Carlo validation of the error tubes on the paper's arm, with a verdict table.

The question: does the real state stay within the tube radius of the nominal prediction?
With a plan `u_0 .. u_{L-1}` (`|u| <= pi/16`) applied open loop from `x_0` (inside the joint
bounds), the nominal model `F` (RK4 of `arm.vector_field`, as `tasks.arm_setup`) and the plant
`x_{k+1} = arm.exact_step(x_k, u_k) + w_k`, `||w_k|| <= eta_1`, the deviation is

    e_m = x(t_k + m) - x*(t_k + m | t_k),    e_{m+1} = A_m e_m + d_m,
    d_m = w_m + [exact_step - F](x_m, u_m) + R_m,   ||R_m|| <= 1/2 c ||e_m||^2,

with `A_m = dF/dx(x*_m, u_m)` and `c` the `xx` Hessian-block bound (`K = 0`). Bounds tested:

* paper: `tube.paper_radius(lam, eta, m) = (lam^m - 1)/(lam - 1) eta`, `lam = max |eig A|`,
  `eta = eta_1 + mismatch` (the paper's eta_2 added gives a valid but vacuous radius). For the
  arm `A = I + N`, `N` nilpotent (the positions follow the angles): `lam = 1` and the radius is
  `m eta`, while `||Phi(m, s)||` grows with `m - s`. Not a bound in general.
* robust: `tube.robust_tube` on `Acl = A_m` (`r_m = eta sum_s ||Phi(m, s+1)||`) with
  `eta = eta_1 + mismatch + 1/2 c r_max^2` at its fixed point.

Experiments (`run_validation`): the distribution of `||e_m||`, `m = 1..L`, over sampled
disturbance sequences of four kinds (`simulate.sample_disturbance`); the exact worst case of
the linear error dynamics (`validation_deviation.linear_worst_case`:
`eta max_{||d||=1} sum_s ||Phi(m, s+1)' d||`); the nonlinear worst case by projected Adam;
the sampled linearization remainder and Hessian norms against their bounds
(`validation_linearization`); and the closed-loop constraint satisfaction of the smooth MPC
with both tubes (`montecarlo.constraint_monte_carlo`). `verdict_table` turns the report into
rows (bound, holds / fails, margin, samples); `python -m jaxmpc.validation --out DIR` writes
them as JSON and Markdown. Sizes: `Sizes.small()` (CPU minutes) and `Sizes.full()` (GPU).
"""

import os
import time
from typing import NamedTuple

import jax
import numpy as np

from ..experiments.montecarlo import constraint_monte_carlo
from ..simulate import DISTURBANCES
from .deviation import (
    DeviationSetup,
    TubeBounds,
    WorstCase,
    deviation_setup,
    gradient_worst_case,
    linear_worst_case,
    sample_deviations,
    tube_bounds,
)
from .linearization import (
    HessianCheck,
    LinearizationCheck,
    hessian_check,
    linearization_check,
)

KINDS = tuple(k for k in DISTURBANCES if k != "zero")
"""The disturbance kinds sampled by the validation (`simulate.DISTURBANCES` but `"zero"`)."""
_TOL = 1e-12


class Sizes(NamedTuple):
    """Experiment sizes. `samples`: disturbance sequences per kind; `random_check`: random
    sequences the gradient search must beat; `restarts`, `iterations`: Adam runs per `m`;
    `lin_points` x `lin_pairs`: linearization samples; `hessian_samples`; closed loop:
    `episodes` x `steps` per task in `tasks` and tube in `tubes`."""

    steps_ahead: int = 30
    samples: int = 2000
    random_check: int = 10_000
    restarts: int = 4
    iterations: int = 150
    lin_points: int = 100
    lin_pairs: int = 50
    hessian_samples: int = 2000
    bound_samples: int = 5000
    episodes: int = 4
    steps: int = 30
    tasks: tuple = ("reaching",)
    tubes: tuple = ("paper", "robust")

    @classmethod
    def small(cls) -> "Sizes":
        """CPU defaults (the notebook's test size)."""
        return cls()

    @classmethod
    def full(cls) -> "Sizes":
        """The issue's sizes: 10^5 sequences per kind, 10^4 closed-loop episodes per case."""
        return cls(
            samples=100_000,
            restarts=16,
            iterations=500,
            lin_points=2000,
            lin_pairs=100,
            hessian_samples=50_000,
            bound_samples=20_000,
            episodes=10_000,
            steps=150,
            tasks=("reaching", "tracking"),
        )

    @classmethod
    def from_env(cls) -> "Sizes":
        """`full()` when the environment variable `JAXMPC_FULL=1`, else `small()`."""
        return cls.full() if os.environ.get("JAXMPC_FULL", "0") == "1" else cls.small()


class ValidationReport(NamedTuple):
    """Everything `verdict_table` needs. `sampled[kind]: (samples, L + 1)` deviations;
    `random_best: (L + 1,)` the best of `sizes.random_check` sphere sequences; `closed_loop`:
    `constraint_monte_carlo` dicts; `seconds`: wall time per stage."""

    sizes: Sizes
    setup: DeviationSetup
    bounds: TubeBounds
    sampled: dict
    linear: WorstCase
    nonlinear: WorstCase
    random_best: np.ndarray
    linearization: LinearizationCheck
    hessian: HessianCheck
    closed_loop: list
    seconds: dict


def run_validation(
    sizes: Sizes | None = None,
    eta_1: float = 1e-3,
    plan: str = "reaching",
    seed: int = 0,
    closed_loop: bool = True,
) -> ValidationReport:
    """Run every experiment at `sizes` (default `Sizes.from_env()`); needs float64 on."""
    if not jax.config.jax_enable_x64:
        raise ValueError("run_validation needs jax.config.update('jax_enable_x64', True)")
    sizes = Sizes.from_env() if sizes is None else sizes
    key = jax.random.key(seed)
    seconds = {}

    def timed(name, fn, *args, **kwargs):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kwargs))
        seconds[name] = time.perf_counter() - start
        return out

    setup = timed(
        "setup",
        deviation_setup,
        plan,
        sizes.steps_ahead,
        eta_1,
        seed=seed,
        bound_samples=sizes.bound_samples,
    )
    bounds = tube_bounds(setup)
    sampled = {}
    for i, kind in enumerate(KINDS):
        sampled[kind] = timed(
            f"sampled_{kind}",
            sample_deviations,
            setup,
            jax.random.fold_in(key, 10 + i),
            kind,
            sizes.samples,
        )
    eta_w = setup.eta_1 + setup.mismatch
    linear = timed("linear_worst_case", linear_worst_case, setup.A, eta_w, jax.random.key(seed))
    nonlinear = timed(
        "gradient_worst_case",
        gradient_worst_case,
        setup,
        jax.random.fold_in(key, 20),
        sizes.restarts,
        sizes.iterations,
        warm_start=linear,
    )
    random_best = timed(
        "random_check",
        sample_deviations,
        setup,
        jax.random.fold_in(key, 30),
        "sphere",
        sizes.random_check,
    ).max(axis=0)
    lin = timed(
        "linearization",
        linearization_check,
        setup,
        jax.random.fold_in(key, 40),
        sizes.lin_points,
        sizes.lin_pairs,
        sizes.bound_samples,
    )
    hess = timed(
        "hessian", hessian_check, setup, jax.random.fold_in(key, 50), sizes.hessian_samples
    )
    loops = []
    if closed_loop:
        start = time.perf_counter()
        for task in sizes.tasks:
            for tube in sizes.tubes:
                loops.append(
                    constraint_monte_carlo(
                        task,
                        tube,
                        sizes.episodes,
                        sizes.steps,
                        eta_1,
                        seed=seed,
                        chunk=min(250, sizes.episodes),
                    )
                )
        seconds["closed_loop"] = time.perf_counter() - start
    return ValidationReport(
        sizes, setup, bounds, sampled, linear, nonlinear, random_best, lin, hess, loops, seconds
    )
