"""Ratios, the paper's Table I next to ours, the goals, Markdown and the plot of `bench.py`."""

from __future__ import annotations

import json
import math
import os

from jaxmpc.experiments.paper import PAPER_TABLE_I
from jaxmpc.report import markdown_table

NAN = float("nan")


def _best(rows, key="median_s"):
    """The smallest `key` among agreeing peer rows (not jaxmpc), with its solver."""
    peers = [
        r for r in rows if not r["solver"].startswith("jaxmpc") and r.get("agree") and key in r
    ]
    return min(((r[key], r["solver"]) for r in peers), default=(NAN, None))


def add_ratios(results):
    single_best, _ = _best(results["ocp2_single"])
    for r in results["ocp2_single"]:
        r["ratio_to_best_peer"] = r["median_s"] / single_best
    loop_best, _ = _best(results["ocp2_loop"])
    for r in results["ocp2_loop"]:
        r["ratio_to_best_peer"] = r["median_s"] / loop_best
    ipopt = [r for r in results["ocp1_single"] if r["solver"] == "casadi+ipopt"]
    for r in results["ocp1_single"]:
        r["ratio_to_best_peer"] = r["median_s"] / ipopt[0]["median_s"] if ipopt else NAN
    ipopt_loop = [r for r in results["loops"] if r["solver"] == "casadi+ipopt"]
    for r in results["loops"]:
        if r["controller"] == "smooth":  # the peers' QP solves over the same loop, summed
            r["ratio_to_best_peer"], r["best_peer"] = (
                r["median_s"] / loop_best,
                _best(results["ocp2_loop"])[1],
            )
        elif ipopt_loop:
            r["ratio_to_best_peer"], r["best_peer"] = (
                r["median_s"] / ipopt_loop[0]["median_s"],
                "casadi+ipopt",
            )


def table_one(results):
    """The paper's Table I (s; i9-9900, MATLAB/YALMIP) next to ours."""
    loops = {r["controller"]: r for r in results["loops"] if r["solver"] == "jaxmpc"}
    single = {
        "smooth": _row(results["ocp2_single"], "jaxmpc"),
        "ideal": _row(results["ocp1_single"], "jaxmpc-sqp"),
    }
    single["time-triggered"] = single["ideal"]  # the same OCP 1
    rows = []
    for name in ("time-triggered", "ideal", "smooth"):
        paper, loop = PAPER_TABLE_I[name], loops.get(name, {})
        one = single[name].get("median_s", NAN)
        rows.append(
            {
                "controller": name,
                "paper_single_s": paper["single_s"],
                "paper_whole_s": paper["whole_s"],
                "ours_single_s": one,
                "ours_per_solve_in_loop_s": loop.get("per_solve_s", NAN),
                "ours_whole_s": loop.get("median_s", NAN),
                "ours_first_call_s": loop.get("first_call_s", NAN),
                "speedup_whole": paper["whole_s"] / loop.get("median_s", NAN),
            }
        )
    return rows


def _row(rows, solver):
    return next((r for r in rows if r["solver"] == solver), {})


def _cpu_peer_rate(results, out_dir):
    """Serial solves/s of the fastest agreeing CPU peer on OCP 2 and where it comes from."""
    if results["machine"]["device"]["platform"] != "cpu":
        for name in ("bench-cpu.json", "bench-cpu-quick.json"):
            path = os.path.join(out_dir, name)
            if os.path.exists(path):
                with open(path) as f:
                    cpu = json.load(f)
                rate, solver = _peer_rate_of(cpu)
                if rate == rate:
                    return rate, f"{solver}, from {name} (CPU run of {cpu['machine']['processor']})"
    rate, solver = _peer_rate_of(results)
    return rate, (f"{solver}, measured in this run" if solver else "no CPU peer measured")


def _peer_rate_of(results):
    t1, s1 = _best(results["ocp2_single"])
    t2, s2 = _best(results["ocp2_loop"], "per_solve_median_s")
    t, s = min((t1, s1), (t2, s2), key=lambda p: p[0] if p[0] == p[0] else math.inf)
    return 1.0 / t, s


def goals(results, out_dir):
    plat = results["machine"]["device"]["platform"]
    kind = results["machine"]["device"]["device_kind"]
    on_cpu = plat == "cpu"
    jax2 = _row(results["ocp2_single"], "jaxmpc")
    t_single1, s1 = _best(results["ocp2_single"])
    t_single2, s2 = _best(results["ocp2_loop"], "per_solve_median_s")
    peer_t, peer = min(
        (t_single1, s1), (t_single2, s2), key=lambda p: p[0] if p[0] == p[0] else math.inf
    )
    smooth = next((r for r in results["loops"] if r["controller"] == "smooth"), {})
    batch = results["batch"]
    top = max(batch, key=lambda r: r["solves_per_s"]) if batch else {}
    rate, source = _cpu_peer_rate(results, out_dir)
    dtype = "float32" if results["options"]["float32"] else "float64"
    acc = top.get("max_du_vs_float64")
    out = []

    def goal(name, figure, target, met, applies=True):
        out.append(
            {
                "goal": name,
                "figure": figure,
                "target": target,
                "met": bool(met) if applies else None,
            }
        )

    goal(
        "(a) CPU single OCP 2 (N=30, float64, linearize+condense+solve) <= fastest peer's solve",
        f"jaxmpc {_ms(jax2.get('median_s'))} vs {peer} {_ms(peer_t)}"
        f" (ratio {jax2.get('median_s', NAN) / peer_t:.2f})",
        "ratio <= 1",
        jax2.get("median_s", NAN) <= peer_t,
        on_cpu,
    )
    goal(
        "(b) CPU whole closed loop (300 steps, smooth MPC) after compilation",
        f"{_ms(smooth.get('median_s'))} (min {_ms(smooth.get('min_s'))})",
        "< 30 ms",
        smooth.get("median_s", NAN) < 0.030,
        on_cpu,
    )
    figure = (
        f"{top.get('solves_per_s', NAN):.3g} solves/s at batch {top.get('batch')}"
        f" on {kind}, {dtype}"
        + (f", max |du| vs float64 {acc:.1e}" if acc is not None else "")
        + f"; {top.get('solves_per_s', NAN) / rate:.3g}x the CPU peer's serial"
        f" {rate:.3g}/s ({source})"
    )
    goal(
        "(c) GPU batched OCP 2 throughput",
        figure,
        ">= 1e6 solves/s and >= 200x the CPU peer",
        top.get("solves_per_s", 0) >= 1e6 and top.get("solves_per_s", 0) >= 200 * rate,
        plat == "gpu",
    )
    goal(
        "(d) CPU first-call compile of the closed loop (smooth)",
        f"first call {smooth.get('first_call_s', NAN):.1f} s"
        f" (compile alone {smooth.get('compile_s', NAN):.1f} s)",
        "< 10 s",
        smooth.get("first_call_s", NAN) < 10.0,
        on_cpu,
    )
    return out


def _ms(s):
    return "n/a" if s is None or s != s else f"{1e3 * s:.3g} ms"


def md_table(rows, columns):
    return markdown_table(rows, columns, digits=3)


def ms(key):
    return lambda r: 1e3 * r[key] if key in r else None


def render(results) -> str:
    m = results["machine"]
    dev = m["device"]
    s = f"# jaxmpc benchmark: {dev['device_kind']} ({dev['platform']})\n\n"
    s += f"Machine: {m['processor']}, {m['cpu_count']} CPUs, {m['platform']}, "
    s += f"Python {m['python']}.\n"
    s += f"Device: `{dev['name']}` ({dev['device_kind']}, {dev['count']} visible).\n"
    s += "Versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()) + ".\n"
    s += f"Options: `{json.dumps(results['options'])}`. Times: median [min, max] over repeats; "
    s += "compile = ahead-of-time `lower().compile()`; first call = compile + first run.\n\n"
    if results["notes"]:
        s += "Notes:\n" + "".join(f"- {n}\n" for n in results["notes"]) + "\n"
    s += "## Goals\n\n" + md_table(
        results["goals"],
        [("goal", "goal"), ("measured", "figure"), ("target", "target"), ("met", "met")],
    )
    s += "\n## Correctness (before timing)\n\n" + md_table(
        results["correctness"],
        [
            ("case", "case"),
            ("solver", "solver"),
            ("reference", "reference"),
            ("max abs du", "max_du"),
            ("objective rel. gap", "max_objective_rgap"),
            ("replay max du", "replay_max_du"),
            ("agree", "agree"),
        ],
    )
    s += "\n## Table I: the paper (i9-9900, MATLAB/YALMIP) next to ours, seconds\n\n"
    s += md_table(
        results["table_one"],
        [
            ("controller", "controller"),
            ("paper single", "paper_single_s"),
            ("paper whole", "paper_whole_s"),
            ("ours single", "ours_single_s"),
            ("ours per solve in loop", "ours_per_solve_in_loop_s"),
            ("ours whole (300 steps)", "ours_whole_s"),
            ("ours first call", "ours_first_call_s"),
            ("whole: paper / ours", "speedup_whole"),
        ],
    )
    s += "\nOurs single: one jitted OCP (smooth: OCP 2 along the loop; others: OCP 1 by SQP "
    s += "from zero inputs).\n"
    cols = [
        ("solver", "solver"),
        ("scope", "scope"),
        ("median ms", ms("median_s")),
        ("min", ms("min_s")),
        ("max", ms("max_s")),
        ("compile s", "compile_s"),
        ("agree", "agree"),
        ("ratio to best peer", "ratio_to_best_peer"),
    ]
    s += "\n## OCP 2, single solution (N = 30, instances of the smooth loop)\n\n" + md_table(
        results["ocp2_single"], cols
    )
    s += "\n## OCP 2 peers over the loop's QP sequence (solve time only, summed)\n\n"
    s += md_table(
        results["ocp2_loop"],
        [
            ("solver", "solver"),
            ("scope", "scope"),
            ("solves", "solves"),
            ("total ms", ms("median_s")),
            ("min", ms("min_s")),
            ("max", ms("max_s")),
            ("per solve ms", ms("per_solve_median_s")),
            ("active set accepted", "active_set_accepted"),
            ("in round 1", "active_set_first_round"),
            ("agree", "agree"),
            ("ratio to best peer", "ratio_to_best_peer"),
        ],
    )
    s += "\n## OCP 1, single solution from zero inputs\n\n" + md_table(
        results["ocp1_single"],
        [
            ("case", "case"),
            ("solver", "solver"),
            ("median ms", ms("median_s")),
            ("min", ms("min_s")),
            ("max", ms("max_s")),
            ("compile s", "compile_s"),
            ("iterations", "iterations"),
            ("ratio to IPOPT", "ratio_to_best_peer"),
        ],
    )
    s += "\n## Whole solution: 300-step closed loops of the reaching task\n\n" + md_table(
        results["loops"],
        [
            ("controller", "controller"),
            ("solver", "solver"),
            ("solves", "solves"),
            ("median s", "median_s"),
            ("min", "min_s"),
            ("max", "max_s"),
            ("compile s", "compile_s"),
            ("first call s", "first_call_s"),
            ("per solve ms", ms("per_solve_s")),
            ("cost", "cost"),
            ("ratio to best peer", "ratio_to_best_peer"),
            ("best peer", "best_peer"),
        ],
    )
    s += (
        "\nThe smooth loop's ratio compares the whole jitted loop (plant, tube, linearize, "
        "condense, "
        "solve) with the best QP peer's solve time alone over the same loop's QPs.\n"
    )
    s += "\n## Scaling: OCP 2 single solve against the horizon\n\n" + md_table(
        results["scaling_N"],
        [
            ("case", "case"),
            ("N", "N"),
            ("median ms", ms("median_s")),
            ("min", ms("min_s")),
            ("max", ms("max_s")),
            ("compile s", "compile_s"),
            ("DAQP ms", ms("daqp_median_s")),
            ("max du vs DAQP", "max_du_vs_daqp"),
        ],
    )
    s += (
        f"\n## Scaling: batched OCP 2 throughput (`jax.vmap`, {dev['device_kind']})\n\n"
        + md_table(
            results["batch"],
            [
                ("case", "case"),
                ("batch", "batch"),
                ("median ms", ms("median_s")),
                ("min", ms("min_s")),
                ("max", ms("max_s")),
                ("compile s", "compile_s"),
                ("solves/s", "solves_per_s"),
                ("solved fraction", "solved_fraction"),
                ("max du vs float64", "max_du_vs_float64"),
            ],
        )
    )
    return s


def plot(results, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    sc = results["scaling_N"]
    a.loglog(
        [r["N"] for r in sc],
        [1e3 * r["median_s"] for r in sc],
        "o-",
        label="jaxmpc OCP 2 (one call)",
    )
    d = [r for r in sc if "daqp_median_s" in r]
    if d:
        a.loglog(
            [r["N"] for r in d],
            [1e3 * r["daqp_median_s"] for r in d],
            "s--",
            label="DAQP (QP alone)",
        )
    a.set(xlabel="horizon N", ylabel="single solve [ms]", title="OCP 2 against N")
    a.legend()
    bt = results["batch"]
    b.loglog([r["batch"] for r in bt], [r["solves_per_s"] for r in bt], "o-", label="jaxmpc vmap")
    rate, source = _cpu_peer_rate(results, os.path.dirname(path))
    if rate == rate:
        b.axhline(
            rate, ls="--", c="gray", label=f"fastest CPU peer, serial ({source.split(',')[0]})"
        )
    b.set(
        xlabel="batch size",
        ylabel="solves / s",
        title=f"throughput on {results['machine']['device']['device_kind']}",
    )
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def finish(results, out_dir, tag):
    """Ratios, Table I and goals into `results`; write the Markdown and the plot; print."""
    os.makedirs(out_dir, exist_ok=True)
    add_ratios(results)
    results["table_one"] = table_one(results)
    results["goals"] = goals(results, out_dir)
    text = render(results)
    with open(os.path.join(out_dir, f"bench-{tag}.md"), "w") as f:
        f.write(text)
    if not plot(results, os.path.join(out_dir, f"bench-{tag}.png")):
        results["notes"].append("matplotlib missing: no plot")
    print("\n" + text)
