"""`jaxmpc.validation.run`: exact linear worst case against brute force, the gradient search
against random sampling, the robust radius in every experiment, the CLI and the notebook."""

import itertools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _refs import require

from jaxmpc import validation
from jaxmpc.tube import norm_radius
from jaxmpc.validation import deviation as vd

# One worker runs this module: its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("test_validation")

ROOT = Path(__file__).resolve().parents[1]


def _brute_force_2d(A, eta, m, grid):
    """max ||e_m|| over w_s = eta (cos a_s, sin a_s) on a grid of angles (the sup of a convex
    function over the product of balls is attained on the spheres)."""
    L = A.shape[0]
    angles = np.linspace(0.0, 2 * np.pi, grid, endpoint=False)
    best = 0.0
    for combo in itertools.product(angles, repeat=m):
        e = np.zeros(2)
        for k in range(m):
            w = eta * np.array([np.cos(combo[k]), np.sin(combo[k])])
            e = (A[k] if k > 0 else np.eye(2)) @ e + w  # A_0 acts on e_0 = 0
        best = max(best, np.linalg.norm(e))
    assert L >= m
    return best


def test_linear_worst_case_matches_brute_force_2d():
    rng = np.random.default_rng(0)
    A = np.array([[[1.0, 0.7], [0.0, 1.0]], [[0.9, -0.4], [0.3, 1.1]], [[1.2, 0.5], [-0.2, 0.8]]])
    A = A + 0.05 * rng.normal(size=A.shape)
    eta, m = 0.1, 3
    wc = vd.linear_worst_case(jnp.asarray(A), eta, jax.random.key(0))
    brute = _brute_force_2d(A, eta, m, grid=72)
    exact = float(wc.value[m])
    # The brute-force grid is a feasible subset: it can only be below, and within its spacing.
    assert brute <= exact * (1 + 1e-12)
    assert exact <= brute * (1 + 5e-3)
    # The attained value equals the dual value at the ascent's fixed point.
    np.testing.assert_allclose(wc.value, wc.dual, rtol=1e-9)
    # The returned sequence is feasible and attains the value.
    w = np.asarray(wc.disturbances[m])
    assert np.all(np.linalg.norm(w, axis=-1) <= eta * (1 + 1e-12))
    e = np.zeros(2)
    for k in range(m):
        e = (A[k] if k > 0 else np.eye(2)) @ e + w[k]
    np.testing.assert_allclose(np.linalg.norm(e), exact, rtol=1e-10)
    # Never above the norm radius.
    assert np.all(np.asarray(wc.value) <= np.asarray(norm_radius(jnp.asarray(A), eta)) + 1e-14)


def test_linear_worst_case_equals_norm_radius_with_shared_singular_vectors():
    # Symmetric commuting A_k = Q diag(a_k) Q': every Phi shares singular vectors, so
    # max_d sum_s ||Phi_s' d|| = sum_s ||Phi_s|| (the top singular vector attains each term).
    rng = np.random.default_rng(1)
    Q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    diag = np.stack([np.array([1.1, 0.9, 0.5, -0.3]) * (1 + 0.01 * k) for k in range(8)])
    A = np.einsum("ij,kj,lj->kil", Q, diag, Q)
    wc = vd.linear_worst_case(jnp.asarray(A), 0.2, jax.random.key(1))
    np.testing.assert_allclose(wc.value, norm_radius(jnp.asarray(A), 0.2), rtol=1e-9)


def test_jordan_block_worst_case_beats_paper_radius():
    L = 10
    A = jnp.broadcast_to(jnp.asarray([[1.0, 1.0], [0.0, 1.0]]), (L, 2, 2))
    wc = vd.linear_worst_case(A, 0.1, jax.random.key(2))
    assert float(wc.value[L]) > 2.5 * 0.1 * L
    assert float(wc.value[L]) <= float(norm_radius(A, 0.1)[L]) * (1 + 1e-12)


@pytest.fixture(scope="module")
def setup():
    return vd.deviation_setup("reaching", steps=12, bound_samples=2000)


def test_gradient_search_beats_best_random_samples(setup):
    random = vd.sample_deviations(setup, jax.random.key(3), "sphere", 10_000).max(axis=0)
    grad = vd.gradient_worst_case(setup, jax.random.key(4), restarts=4, iterations=150)
    value = np.asarray(grad.value)
    assert np.all(value[1:] >= random[1:] * (1 - 1e-6))
    # The sequences are feasible and reproduce the value on the plant.
    ws = np.asarray(grad.disturbances)
    assert np.all(np.linalg.norm(ws, axis=-1) <= float(setup.eta_1) * (1 + 1e-12))
    m = setup.us.shape[0]
    np.testing.assert_allclose(vd.deviations(setup, grad.disturbances[m])[m], value[m], rtol=1e-9)


def test_robust_radius_never_exceeded_paper_radius_fails(setup):
    bounds = vd.tube_bounds(setup)
    assert bool(bounds.settled)
    cert = np.asarray(bounds.robust)
    for i, kind in enumerate(validation.KINDS):
        dev = vd.sample_deviations(setup, jax.random.key(10 + i), kind, 2000)
        assert np.all(dev <= cert * (1 + 1e-12)), kind
    linear = vd.linear_worst_case(setup.A, setup.eta_1 + setup.mismatch, jax.random.key(5))
    grad = vd.gradient_worst_case(setup, jax.random.key(6), 2, 100, warm_start=linear)
    assert np.all(np.asarray(grad.value) <= cert * (1 + 1e-12))
    assert np.all(np.asarray(linear.value) <= cert * (1 + 1e-12))
    # The expected finding: lam = 1 but A is non-normal, the paper's m eta is beaten.
    assert float(setup.lam) == pytest.approx(1.0, abs=1e-9)
    L = setup.us.shape[0]
    assert float(grad.value[L]) > float(bounds.paper[L])


def test_linearization_and_hessian_checks(setup):
    from jaxmpc.validation.linearization import hessian_check, linearization_check

    lin = linearization_check(setup, jax.random.key(7), points=20, pairs=20, bound_samples=500)
    assert lin.errors.max() <= lin.taylor
    assert lin.eta_2_paper > lin.eta_2_paper_no_omega > 0
    h = hessian_check(setup, jax.random.key(8), samples=300)
    assert h.euler.max() <= h.euler_proven


def _run_cells(nb) -> dict:
    """Run the notebook's code cells in order through IPython in this process (its shell and
    display system), writing each cell's printed text and rich outputs into the cell as a
    kernel would; an error in a cell fails the test. Here rather than in a kernel: the
    namespace comes back for the checks on the report, and the kernel's start, its imports and
    its cache writes (`compile_cache.enable()` stores every program) are not paid."""
    import matplotlib.pyplot as plt
    from IPython.core.interactiveshell import InteractiveShell
    from IPython.utils.capture import capture_output

    shell = InteractiveShell.instance()
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        with capture_output() as captured:
            result = shell.run_cell(cell.source, store_history=False)
        result.raise_error()
        cell.outputs = [{"output_type": "stream", "name": "stdout", "text": captured.stdout}]
        cell.outputs += [{"output_type": "display_data", "data": o.data} for o in captured.outputs]
    plt.close("all")
    return shell.user_ns


@pytest.mark.slow
def test_notebook_executes(tmp_path):
    nbformat = require("nbformat")
    require("IPython")

    def verdicts(nb) -> dict:
        """From an executed notebook's outputs: the verdict table (rows of the Markdown table,
        by column name) and the `VERDICT` summary line."""
        text, table = "", []
        for cell in nb.cells:
            for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
                text += out.get("text", "")
                markdown = out.get("data", {}).get("text/markdown", "")
                lines = [s for s in markdown.splitlines() if s.startswith("|")]
                if lines and lines[0].startswith("| check |"):
                    head = [c.strip() for c in lines[0].strip("|").split("|")]
                    for line in lines[2:]:
                        cells = [c.strip() for c in line.strip("|").split("|")]
                        row = dict(zip(head, cells, strict=True))
                        row["verdict"] = row["verdict"].strip("*")
                        table.append(row)
        line = next((s for s in text.splitlines() if s.startswith("VERDICT ")), None)
        summary = None if line is None else json.loads(line.removeprefix("VERDICT "))
        return {"table": table, "summary": summary}

    path = ROOT / "notebooks" / "tube_validation.ipynb"
    stored = verdicts(nbformat.read(path, as_version=4))
    assert stored["table"], "the stored notebook must hold its executed verdict table"
    nb = nbformat.read(path, as_version=4)
    namespace = _run_cells(nb)
    computed = verdicts(nb)
    verdict = computed["summary"]
    # The findings the README states: the paper's radius fails from m = 2, the library's tube
    # holds in every deviation check, and nothing else fails.
    assert verdict["paper_radius_fails_from_m"] == 2
    assert not verdict["paper_radius_holds"]
    assert verdict["tube_holds"] and verdict["tube_min_margin"] > 0.0
    assert all(
        c.endswith(validation.report.PAPER_SUFFIX) or "eta_2" in c for c in verdict["failing"]
    )
    # The verdicts stored in the notebook (what a reader sees) are the ones it computes now:
    # the same checks, each holding or failing alike, the same summary.
    assert [(r["check"], r["verdict"]) for r in computed["table"]] == [
        (r["check"], r["verdict"]) for r in stored["table"]
    ]
    for key in ("paper_radius_fails_from_m", "paper_radius_holds", "tube_holds", "failing"):
        assert verdict[key] == stored["summary"][key], key
    np.testing.assert_allclose(
        verdict["tube_min_margin"], stored["summary"]["tube_min_margin"], rtol=1e-3
    )

    # The report behind it: its rows by name, and the files `write_outputs` writes.
    report, rows = namespace["report"], namespace["rows"]
    by_name = {r["check"]: r for r in rows}
    assert all(r["holds"] for r in rows if r["check"].endswith("vs robust tube"))
    assert by_name["gradient search vs best random sequence"]["holds"]
    assert by_name["linearization remainder vs Taylor bound"]["holds"]
    assert not by_name["linear worst case vs paper radius"]["holds"]
    data = validation.write_outputs(report, tmp_path)
    loaded = json.loads((tmp_path / "verdict.json").read_text())
    assert loaded["verdict"] == json.loads(json.dumps(data["verdict"]))
    assert [r["check"] for r in loaded["verdict"]] == [r["check"] for r in computed["table"]]
    assert "FAILS" in (tmp_path / "verdict.md").read_text()
    assert loaded["counterexample"]["deviation"] > loaded["counterexample"]["paper_radius"]
