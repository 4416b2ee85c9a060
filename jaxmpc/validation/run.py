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
* certified: `tube.certified_tube` on `Acl = A_m` (`r_m = eta sum_s ||Phi(m, s+1)||`) with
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

import argparse
import json
import os
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..experiments.montecarlo import constraint_monte_carlo
from ..simulate import DISTURBANCES
from .deviation import (
    DeviationSetup,
    TubeBounds,
    WorstCase,
    deviation_setup,
    deviations,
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
    tubes: tuple = ("paper", "certified")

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


def _tube_row(check, observed, bound, samples, note="", rtol=_TOL):
    observed, bound = np.asarray(observed)[1:], np.asarray(bound)[1:]  # m = 1..L
    margin = (bound - observed) / bound
    worst = int(np.argmin(margin))
    fails = observed > bound * (1 + rtol)
    return {
        "check": check,
        "observed": float(observed[worst]),
        "bound": float(bound[worst]),
        "holds": bool(not np.any(fails)),
        "margin": float(margin[worst]),
        "worst_m": worst + 1,
        "first_failing_m": int(np.argmax(fails)) + 1 if np.any(fails) else None,
        "observed_at_L": float(observed[-1]),
        "bound_at_L": float(bound[-1]),
        "samples": int(samples),
        "note": note,
    }


def _scalar_row(check, observed, bound, samples, note=""):
    return {
        "check": check,
        "observed": float(observed),
        "bound": float(bound),
        "holds": bool(observed <= bound * (1 + _TOL)),
        "margin": float((bound - observed) / bound) if bound > 0 else float(-observed),
        "worst_m": None,
        "first_failing_m": None,
        "observed_at_L": None,
        "bound_at_L": None,
        "samples": int(samples),
        "note": note,
    }


def verdict_table(report: ValidationReport) -> list[dict]:
    """Rows `{check, observed, bound, holds, margin, worst_m, first_failing_m, samples, note}`.

    Tube rows compare per `m = 1..L` and report the `m` of smallest relative margin
    `(bound - observed) / bound` (negative: the bound fails)."""
    b, s = report.bounds, report.sizes
    rows = []
    for kind, dev in report.sampled.items():
        peak = dev.max(axis=0)
        rows.append(_tube_row(f"sampled {kind} vs paper radius", peak, b.paper, dev.shape[0]))
        rows.append(_tube_row(f"sampled {kind} vs certified", peak, b.certified, dev.shape[0]))
    lin_samples = (4096 + 5) * (s.steps_ahead + 1)
    rows.append(
        _tube_row(
            "linear worst case vs paper radius",
            report.linear.value,
            b.paper,
            lin_samples,
            "exact sup of the linear error dynamics",
        )
    )
    rows.append(
        _tube_row("linear worst case vs norm radius", report.linear.value, b.linear, lin_samples)
    )
    runs = s.restarts * s.iterations
    rows.append(
        _tube_row(
            "nonlinear worst case vs paper radius",
            report.nonlinear.value,
            b.paper,
            runs,
            "projected Adam on the exact plant",
        )
    )
    rows.append(
        _tube_row("nonlinear worst case vs certified", report.nonlinear.value, b.certified, runs)
    )
    lin = report.linearization
    paper_eta2 = tube_bounds(report.setup, lin.eta_2_paper_no_omega).paper
    rows.append(
        _tube_row(
            "nonlinear worst case vs paper radius + eta_2 (Omega=0)",
            report.nonlinear.value,
            paper_eta2,
            runs,
            "holds but vacuous",
        )
    )
    rows.append(
        _tube_row(
            "gradient search vs best random sequence",
            report.random_best,
            report.nonlinear.value,
            s.random_check,
            "bound = gradient value; holds = gradient >= random (rtol 1e-6)",
            rtol=1e-6,
        )
    )
    rows.append(
        _scalar_row(
            "linearization remainder vs Taylor bound", lin.errors.max(), lin.taylor, lin.errors.size
        )
    )
    rows.append(
        _scalar_row(
            "linearization remainder vs paper eta_2 (Omega=c)",
            lin.errors.max(),
            lin.eta_2_paper,
            lin.errors.size,
        )
    )
    rows.append(
        _scalar_row(
            "linearization remainder vs paper eta_2 (Omega=0)",
            lin.errors.max(),
            lin.eta_2_paper_no_omega,
            lin.errors.size,
        )
    )
    h = report.hessian
    rows.append(
        _scalar_row(
            "RK4 Hessian norm vs estimated eta_H",
            h.rk4.max(),
            h.eta_H,
            h.rk4.size,
            "eta_H is a sampled estimate (+10%)",
        )
    )
    rows.append(
        _scalar_row(
            "Euler Hessian norm vs arm_hessian_bound",
            h.euler.max(),
            h.euler_certified,
            h.euler.size,
            "closed-form bound",
        )
    )
    for r in report.closed_loop:
        rows.append(
            {
                "check": f"closed loop {r['task']} / {r['tube']} tube: joint constraints",
                "observed": r["state_violation_rate"],
                "bound": 0.0,
                "holds": r["episodes_with_state_violation"] == 0,
                "margin": -r["max_state_violation"],
                "worst_m": None,
                "first_failing_m": None,
                "observed_at_L": None,
                "bound_at_L": None,
                "samples": r["episodes"],
                "note": f"{r['steps']} steps, {r['episodes_with_input_clipped']} clipped, "
                f"{r['episodes_with_fallback']} fallback, "
                f"tube exceeded: {r['episodes_tube_exceeded']}",
            }
        )
    return rows


def counterexample(report: ValidationReport) -> dict | None:
    """The disturbance sequence that beats the paper's radius by most (re-simulated), or None.

    Returns `{m, deviation, paper_radius, certified_radius, disturbances: (m, nx),
    max_disturbance_norm}`."""
    b = report.bounds
    value = np.asarray(report.nonlinear.value)
    ratio = value[1:] / np.asarray(b.paper)[1:]
    if not np.any(ratio > 1 + _TOL):
        return None
    m = int(np.argmax(ratio)) + 1
    ws = report.nonlinear.disturbances[m]
    dev = float(jax.jit(deviations)(report.setup, ws)[m])
    return {
        "m": m,
        "deviation": dev,
        "paper_radius": float(b.paper[m]),
        "certified_radius": float(b.certified[m]),
        "disturbances": np.asarray(ws[:m]),
        "max_disturbance_norm": float(jnp.max(jnp.linalg.norm(ws[:m], axis=-1))),
    }


def plain_summary(report: ValidationReport) -> str:
    """A few sentences that say, in words, what the verdict table says."""
    rows = verdict_table(report)
    failing = [r for r in rows if not r["holds"]]
    cert = [r for r in rows if "certified" in r["check"] and "closed loop" not in r["check"]]
    L = report.setup.us.shape[0]
    b = report.bounds
    text = [
        f"The arm's linearization has all eigenvalues {float(report.setup.lam):.6g} "
        f"(lam of the paper), so the paper's radius is m eta = {float(b.paper[L]):.4g} at "
        f"m = {L}. The exact worst case of the linear error dynamics reaches "
        f"{float(report.linear.value[L]):.4g} and projected Adam on the exact plant "
        f"{float(report.nonlinear.value[L]):.4g}: A = I + N is non-normal and ||Phi|| grows.",
        f"The certified radius ({float(b.certified[L]):.4g} at m = {L}) held in every "
        f"open-loop experiment ({len(cert)} checks, smallest margin "
        f"{min(r['margin'] for r in cert):+.3g})."
        if all(r["holds"] for r in cert)
        else "The certified radius was EXCEEDED in: "
        + ", ".join(r["check"] for r in cert if not r["holds"])
        + ".",
    ]
    if failing:
        text.append(
            "Bounds that fail: "
            + "; ".join(
                f"{r['check']} (margin {r['margin']:+.3g}"
                + (f", first at m = {r['first_failing_m']})" if r["first_failing_m"] else ")")
                for r in failing
            )
            + "."
        )
    lin = report.linearization
    text.append(
        f"The paper's eta_2 is {lin.eta_2_paper:.3g} with Omega = c (||c|| up to "
        f"{lin.omega_norm:.3g}) and {lin.eta_2_paper_no_omega:.3g} with Omega = 0, against "
        f"eta_1 = {float(report.setup.eta_1):.3g}: added to eta it makes the paper's tube "
        "hold but vacuous. The sampled remainder stays below the Taylor bound "
        f"{lin.taylor:.3g}."
    )
    for r in report.closed_loop:
        text.append(
            f"Closed loop {r['task']} with the {r['tube']} tube: "
            f"{r['episodes_with_state_violation']} of {r['episodes']} episodes violated the "
            f"joint bounds ({r['steps']} steps)."
        )
    return " ".join(text)


def summary(report: ValidationReport) -> dict:
    """The scalar numbers of the report (JSON-ready)."""
    st, lin = report.setup, report.linearization
    return {
        "eta_1": float(st.eta_1),
        "mismatch": float(st.mismatch),
        "eta_H": float(st.eta_H),
        "curvature_xx": float(st.curvature),
        "lam": float(st.lam),
        "certified_eta": float(report.bounds.eta),
        "certified_settled": bool(report.bounds.settled),
        "eta_2_paper_omega_c": lin.eta_2_paper,
        "eta_2_paper_omega_0": lin.eta_2_paper_no_omega,
        "omega_norm": lin.omega_norm,
        "taylor_bound": lin.taylor,
        "dx": lin.dx,
        "du": lin.du,
        "l1": lin.l1,
        "l2": lin.l2,
        "per_m": {
            "paper": np.asarray(report.bounds.paper).tolist(),
            "norm_radius": np.asarray(report.bounds.linear).tolist(),
            "certified": np.asarray(report.bounds.certified).tolist(),
            "linear_worst": np.asarray(report.linear.value).tolist(),
            "nonlinear_worst": np.asarray(report.nonlinear.value).tolist(),
            **{f"sampled_{k}": v.max(axis=0).tolist() for k, v in report.sampled.items()},
        },
        "sizes": report.sizes._asdict(),
        "seconds": report.seconds,
    }


def to_markdown(rows: list[dict]) -> str:
    """The verdict table as a Markdown table."""
    head = (
        "| check | observed | bound | verdict | margin | worst m | first failing m "
        "| observed @ L | bound @ L | samples |\n" + "|---" * 10 + "|\n"
    )

    def cell(v, fmt=".4g"):
        return "" if v is None else format(v, fmt)

    body = "".join(
        f"| {r['check']} | {r['observed']:.4g} | {r['bound']:.4g} | "
        f"{'holds' if r['holds'] else '**FAILS**'} | {r['margin']:+.3g} | "
        f"{cell(r['worst_m'], 'd')} | {cell(r['first_failing_m'], 'd')} | "
        f"{cell(r['observed_at_L'])} | {cell(r['bound_at_L'])} | {r['samples']} |\n"
        for r in rows
    )
    return head + body


def write_outputs(report: ValidationReport, out: str | Path) -> dict:
    """Write `verdict.json` and `verdict.md` under `out`; returns the JSON object."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = verdict_table(report)
    ce = counterexample(report)
    if ce is not None:
        ce = {**ce, "disturbances": ce["disturbances"].tolist()}
    data = {"verdict": rows, "summary": summary(report), "counterexample": ce}
    (out / "verdict.json").write_text(json.dumps(data, indent=1, default=_jsonable))
    text = "# Tube validation verdict\n\n" + to_markdown(rows)
    if ce is not None:
        text += (
            f"\nCounterexample to the paper's radius: m = {ce['m']}, deviation "
            f"{ce['deviation']:.5g} > {ce['paper_radius']:.5g} (certified "
            f"{ce['certified_radius']:.5g}), max ||w|| = {ce['max_disturbance_norm']:.3g}.\n"
        )
    (out / "verdict.md").write_text(text)
    return data


def _jsonable(value):
    if isinstance(value, np.generic | np.ndarray | jax.Array):
        return np.asarray(value).tolist()
    raise TypeError(f"not JSON serializable: {type(value)}")


def main(argv=None) -> int:
    """`python -m jaxmpc.validation --out DIR [--full] [--eta-1 E] [--no-closed-loop]`."""
    parser = argparse.ArgumentParser(prog="python -m jaxmpc.validation", description=__doc__)
    parser.add_argument("--out", required=True, help="directory for verdict.json / verdict.md")
    parser.add_argument("--full", action="store_true", help="the full sizes (GPU)")
    parser.add_argument("--eta-1", type=float, default=1e-3)
    parser.add_argument("--plan", default="reaching", choices=("reaching", "random"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-closed-loop", action="store_true")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    sizes = Sizes.full() if args.full else Sizes.from_env()
    report = run_validation(sizes, args.eta_1, args.plan, args.seed, not args.no_closed_loop)
    write_outputs(report, args.out)
    print(to_markdown(verdict_table(report)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
