"""`linalg.bidiagonal_solve`'s two forms on the default device: the platform rule's evidence.

    python benchmarks/gpu_forms.py [--out DIR]

Times the scan (`scan_solve`, the CPU's branch) and the doubling (`doubling_solve`, every
other platform's) of `(I - L)^{-1} Y` (N = 30, n = 5, 91 columns: the condensing's shape), one
problem and a `vmap` batch (`--batch`, 1024), float32 and float64, inside a compiled `fori_loop`
(100 calls, 10 for the batch; median of 5), on `jax.devices()[0]`; checks both against each
other. Results go to `benchmarks/results/gpu_forms-<platform>.{json,md}`.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(HERE)]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import in_loop_us  # noqa: E402

from jaxmpc import linalg  # noqa: E402

FORMS = {"scan": linalg.scan_solve, "doubling": linalg.doubling_solve}
# DEFAULT: the platform's default for float32 products (TF32 on recent NVIDIA GPUs); HIGHEST:
# full float32, what `linalg` uses.
PRECISIONS = (jax.lax.Precision.DEFAULT, jax.lax.Precision.HIGHEST)


def float64_reference(A: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """`x_k = A_k x_{k-1} + Y_k` (`x_{-1} = 0`) in float64 NumPy, any leading batch axes."""
    x, out = np.zeros_like(Y[..., 0, :, :]), np.empty_like(Y)
    for k in range(Y.shape[-3]):
        x = A[..., k, :, :] @ x + Y[..., k, :, :]
        out[..., k, :, :] = x
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024, help="the vmap batch size")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    device = jax.devices()[0]
    rng = np.random.default_rng(0)
    rows = []
    for dtype in (jnp.float32, jnp.float64):
        for batch in (None, args.batch):
            shape = () if batch is None else (batch,)
            A = jnp.asarray(np.eye(5) + 0.05 * rng.standard_normal((*shape, 30, 5, 5)), dtype)
            Y = jnp.asarray(rng.standard_normal((*shape, 30, 5, 91)), dtype)
            reference = float64_reference(np.asarray(A, np.float64), np.asarray(Y, np.float64))
            for name, solve in FORMS.items():
                for precision in PRECISIONS:
                    f = functools.partial(solve, precision=precision)
                    f = f if batch is None else jax.vmap(f)
                    err = float(np.max(np.abs(np.asarray(f(A, Y), np.float64) - reference)))
                    calls = 100 if batch is None else 10
                    us = in_loop_us(lambda y, a, f=f: f(a, y), Y, A, calls=calls, repeats=5)
                    rows.append(
                        {"dtype": jnp.dtype(dtype).name, "batch": batch or 1, "form": name,
                         "precision": precision.name, "us": us, "max_abs_err": err}
                    )  # fmt: skip
    result = {"device": str(device), "device_kind": device.device_kind, "jax": jax.__version__,
              "host": platform.node(), "rows": rows}  # fmt: skip
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, f"gpu_forms-{device.platform}")
    with open(stem + ".json", "w") as f:
        json.dump(result, f, indent=1)
    md = [
        f"# bidiagonal_solve's forms on {device.device_kind} ({device.platform})",
        "",
        f"jax {jax.__version__}; one call inside a compiled loop of 100.",
        "",
        "Error: the largest absolute difference from a float64 NumPy recursion of the same data",
        "(values of order 10-100).",
        "",
        "| dtype | batch | form | matmul precision | median us per call | max abs error |",
        "|---|---|---|---|---|---|",
        *(f"| {r['dtype']} | {r['batch']} | {r['form']} | {r['precision']} | {r['us']:.1f} | "
          f"{r['max_abs_err']:.2g} |" for r in rows),
    ]  # fmt: skip
    with open(stem + ".md", "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
