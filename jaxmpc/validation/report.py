"""The tube validation's verdict: rows, counterexample, summaries, JSON and Markdown files."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..report import jsonable, markdown_table
from .deviation import deviations, tube_bounds
from .run import ValidationReport

_TOL = 1e-12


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
    return [
        *_deviation_rows(report),
        *_linearization_rows(report),
        *(_closed_loop_row(r) for r in report.closed_loop),
    ]


def _deviation_rows(report: ValidationReport) -> list[dict]:
    """Sampled, exact linear and nonlinear worst-case deviations against the radii."""
    b, s = report.bounds, report.sizes
    rows = []
    for kind, dev in report.sampled.items():
        peak = dev.max(axis=0)
        rows.append(_tube_row(f"sampled {kind} {PAPER_SUFFIX}", peak, b.paper, dev.shape[0]))
        rows.append(_tube_row(f"sampled {kind} {TUBE_SUFFIX}", peak, b.robust, dev.shape[0]))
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
        _tube_row("nonlinear worst case vs robust tube", report.nonlinear.value, b.robust, runs)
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
    return rows


def _linearization_rows(report: ValidationReport) -> list[dict]:
    """The sampled linearization remainder and Hessian norms against their bounds."""
    lin, rows = report.linearization, []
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
            h.euler_proven,
            h.euler.size,
            "closed-form bound",
        )
    )
    return rows


def _closed_loop_row(r: dict) -> dict:
    """One closed-loop constraint Monte Carlo result as a verdict row."""
    return {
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


PAPER_SUFFIX = "vs paper radius"
TUBE_SUFFIX = "vs robust tube"


def verdict_summary(rows: list[dict]) -> dict:
    """The verdicts in a few fields, for tests and reports: `paper_radius_fails_from_m` (the
    smallest `m` at which a deviation exceeds the paper's radius, or None), `paper_radius_holds`,
    `tube_holds` (every deviation row against the library's tube holds), `tube_min_margin`, and
    `failing` (the names of every failing check)."""
    paper = [r for r in rows if r["check"].endswith(PAPER_SUFFIX)]
    tube = [r for r in rows if r["check"].endswith(TUBE_SUFFIX)]
    first = [r["first_failing_m"] for r in paper if r["first_failing_m"] is not None]
    return {
        "paper_radius_fails_from_m": min(first) if first else None,
        "paper_radius_holds": all(r["holds"] for r in paper),
        "tube_holds": bool(tube) and all(r["holds"] for r in tube),
        "tube_min_margin": min((r["margin"] for r in tube), default=None),
        "failing": [r["check"] for r in rows if not r["holds"]],
    }


def counterexample(report: ValidationReport) -> dict | None:
    """The disturbance sequence that beats the paper's radius by most (re-simulated), or None.

    Returns `{m, deviation, paper_radius, robust_radius, disturbances: (m, nx),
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
        "robust_radius": float(b.robust[m]),
        "disturbances": np.asarray(ws[:m]),
        "max_disturbance_norm": float(jnp.max(jnp.linalg.norm(ws[:m], axis=-1))),
    }


def plain_summary(report: ValidationReport) -> str:
    """A few sentences that say, in words, what the verdict table says."""
    rows = verdict_table(report)
    failing = [r for r in rows if not r["holds"]]
    cert = [r for r in rows if "robust" in r["check"] and "closed loop" not in r["check"]]
    L = report.setup.us.shape[0]
    b = report.bounds
    text = [
        f"The arm's linearization has all eigenvalues {float(report.setup.lam):.6g} "
        f"(lam of the paper), so the paper's radius is m eta = {float(b.paper[L]):.4g} at "
        f"m = {L}. The exact worst case of the linear error dynamics reaches "
        f"{float(report.linear.value[L]):.4g} and projected Adam on the exact plant "
        f"{float(report.nonlinear.value[L]):.4g}: A = I + N is non-normal and ||Phi|| grows.",
        f"The robust radius ({float(b.robust[L]):.4g} at m = {L}) held in every "
        f"open-loop experiment ({len(cert)} checks, smallest margin "
        f"{min(r['margin'] for r in cert):+.3g})."
        if all(r["holds"] for r in cert)
        else "The robust radius was EXCEEDED in: "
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
        "robust_eta": float(report.bounds.eta),
        "robust_settled": bool(report.bounds.settled),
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
            "robust": np.asarray(report.bounds.robust).tolist(),
            "linear_worst": np.asarray(report.linear.value).tolist(),
            "nonlinear_worst": np.asarray(report.nonlinear.value).tolist(),
            **{f"sampled_{k}": v.max(axis=0).tolist() for k, v in report.sampled.items()},
        },
        "sizes": report.sizes._asdict(),
        "seconds": report.seconds,
    }


def to_markdown(rows: list[dict]) -> str:
    """The verdict table as a Markdown table."""
    columns = [
        ("check", "check"),
        ("observed", "observed"),
        ("bound", "bound"),
        ("verdict", lambda r: "holds" if r["holds"] else "**FAILS**"),
        ("margin", lambda r: f"{r['margin']:+.3g}"),
        ("worst m", "worst_m"),
        ("first failing m", lambda r: "" if r["first_failing_m"] is None else r["first_failing_m"]),
        ("observed @ L", lambda r: "" if r["observed_at_L"] is None else r["observed_at_L"]),
        ("bound @ L", lambda r: "" if r["bound_at_L"] is None else r["bound_at_L"]),
        ("samples", "samples"),
    ]
    return markdown_table(rows, columns)


def write_outputs(report: ValidationReport, out: str | Path) -> dict:
    """Write `verdict.json` and `verdict.md` under `out`; returns the JSON object."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = verdict_table(report)
    ce = counterexample(report)
    if ce is not None:
        ce = {**ce, "disturbances": ce["disturbances"].tolist()}
    data = {"verdict": rows, "summary": summary(report), "counterexample": ce}
    (out / "verdict.json").write_text(json.dumps(data, indent=1, default=jsonable))
    text = "# Tube validation verdict\n\n" + to_markdown(rows)
    if ce is not None:
        text += (
            f"\nCounterexample to the paper's radius: m = {ce['m']}, deviation "
            f"{ce['deviation']:.5g} > {ce['paper_radius']:.5g} (robust "
            f"{ce['robust_radius']:.5g}), max ||w|| = {ce['max_disturbance_norm']:.3g}.\n"
        )
    (out / "verdict.md").write_text(text)
    return data
