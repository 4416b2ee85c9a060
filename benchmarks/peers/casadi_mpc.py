"""OCP 1 of the paper written independently in CasADi and solved by IPOPT: a reference peer.

Nothing here calls jaxmpc's OCP code (no `mpc`, `ocp`, `qp`, `linearize`); jaxmpc is used only
for data (the task's `x0` and reference, the terminal weight `P` from `arm.joint_space_lqr`,
which the caller passes in as a number matrix) and for the exact plant in the closed loop.

The OCP at one sample, with the measured state `x0`, the reference window `xr: (N + 1, 5)`:

    min  sum_{k<N} ||x_k - xr_k||_Q^2 + ||u_k||_R^2 + ||x_N - xr_N||_P^2
    s.t. x_0 = x0,  x_{k+1} = F(x_k, u_k)  (k < N),
         th_lo <= x_k[2:] <= th_hi  (k = 1..N),   |u_k| <= pi/16  (k < N),

where `F` is one classical RK4 step (delta = 0.1 s) of the arm's vector field
`dx/dt = [J(th); I] u`, `J(th) = [[-l1 s1, -l2 s2, -l3 s3], [l1 c1, l2 c2, l3 c3]]`, written in
CasADi symbolics below. Multiple shooting, decision vector `w = (vec X: (N + 1) * 5,
vec U: N * 3)`, constraints `g = (x_0 - x0, x_{k+1} - F(x_k, u_k))`, parameters
`p = (x0: 5, vec xr: (N + 1) * 5, vec P: 25)`. The solver is built once (`nlpsol`) and reused;
each closed-loop solve is warm-started (primal and dual) from the previous solution shifted by
one sample.
"""

import math
import time
from typing import NamedTuple

import casadi as ca
import numpy as np

NX, NU = 5, 3
LENGTHS = (math.sqrt(5.0), math.sqrt(5.0), math.sqrt(10.0))
THETA_LOWER = (math.pi / 2, 0.0, 0.0)
THETA_UPPER = (math.pi, math.pi, math.pi / 2)
U_MAX = math.pi / 16


class Guess(NamedTuple):
    """A primal-dual point of the NLP: `w: (nw,)`, `lam_x: (nw,)`, `lam_g: (ng,)`."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray


def arm_vector_field(x, u, lengths=LENGTHS):
    """`[J(th) u; u]` in CasADi symbolics, `x: (5,)`, `u: (3,)`."""
    th = x[2:]
    px = sum(-lengths[i] * ca.sin(th[i]) * u[i] for i in range(NU))
    py = sum(lengths[i] * ca.cos(th[i]) * u[i] for i in range(NU))
    return ca.vertcat(px, py, u)


def rk4_step(f, x, u, delta):
    """One classical RK4 step of `f(x, u)` over `delta` (zero-order hold on `u`)."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * delta * k1, u)
    k3 = f(x + 0.5 * delta * k2, u)
    k4 = f(x + delta * k3, u)
    return x + (delta / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


class CasadiMPC:
    """The nonlinear OCP 1 as one IPOPT `nlpsol`, built once.

    `solve(x0, x_ref_window, P, warm_start=None) -> (u_plan: (N, 3), stats)`;
    `closed_loop(task, steps, disturbances) -> dict(xs, us, cost, solve_times, ...)`.
    """

    def __init__(
        self,
        horizon: int = 30,
        delta: float = 0.1,
        Q=None,
        R=None,
        lengths=LENGTHS,
        tol: float = 1e-10,
        max_iter: int = 500,
    ):
        self.N, self.delta = horizon, delta
        self.lengths = tuple(float(v) for v in lengths)
        self.Q = 0.1 * np.eye(NX) if Q is None else np.asarray(Q, float)
        self.R = 0.01 * np.eye(NU) if R is None else np.asarray(R, float)
        N = horizon

        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        field = lambda x, u: arm_vector_field(x, u, self.lengths)  # noqa: E731
        self.model = ca.Function("F", [x, u], [rk4_step(field, x, u, delta)])

        X = ca.SX.sym("X", NX, N + 1)  # column k is x_k
        U = ca.SX.sym("U", NU, N)
        x0 = ca.SX.sym("x0", NX)
        xr = ca.SX.sym("xr", NX, N + 1)
        P = ca.SX.sym("P", NX, NX)
        Qm, Rm = ca.DM(self.Q), ca.DM(self.R)

        J = 0
        g = [X[:, 0] - x0]
        for k in range(N):
            dx = X[:, k] - xr[:, k]
            J += ca.bilin(Qm, dx, dx) + ca.bilin(Rm, U[:, k], U[:, k])
            g.append(X[:, k + 1] - self.model(X[:, k], U[:, k]))
        dN = X[:, N] - xr[:, N]
        J += ca.bilin(P, dN, dN)

        w = ca.vertcat(ca.vec(X), ca.vec(U))
        p = ca.vertcat(x0, ca.vec(xr), ca.vec(P))
        opts = {
            "print_time": False,
            "ipopt": {
                "tol": tol,
                "max_iter": max_iter,
                "print_level": 0,
                "sb": "yes",
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-9,
                "warm_start_bound_frac": 1e-9,
                "warm_start_slack_bound_push": 1e-9,
                "warm_start_slack_bound_frac": 1e-9,
                "warm_start_mult_bound_push": 1e-9,
                "mu_init": 1e-4,
                # IPOPT relaxes bounds by 1e-8 by default: u would end 1e-8 beyond pi/16.
                "bound_relax_factor": 0.0,
            },
        }
        self.solver = ca.nlpsol(
            "ocp1", "ipopt", {"x": w, "f": J, "g": ca.vertcat(*g), "p": p}, opts
        )
        self.nw, self.ng = w.shape[0], NX * (N + 1)

        # Bounds on w: angles of x_1..x_N and all inputs; x_0 and the positions are free.
        inf = np.inf
        x_lo = np.full((N + 1, NX), -inf)
        x_hi = np.full((N + 1, NX), inf)
        x_lo[1:, 2:], x_hi[1:, 2:] = THETA_LOWER, THETA_UPPER
        u_lo, u_hi = np.full((N, NU), -U_MAX), np.full((N, NU), U_MAX)
        self.lbw = np.concatenate([x_lo.ravel(), u_lo.ravel()])
        self.ubw = np.concatenate([x_hi.ravel(), u_hi.ravel()])
        self.g_zero = np.zeros(self.ng)

    # -- packing: w = (vec X, vec U) with CasADi's column-major vec of (NX, N + 1) / (NU, N),
    # i.e. stage-major rows of xs: (N + 1, NX) and us: (N, NU).
    def unpack(self, w):
        """`(xs: (N + 1, 5), us: (N, 3))` of a decision vector."""
        w = np.asarray(w).ravel()
        n_x = NX * (self.N + 1)
        return w[:n_x].reshape(self.N + 1, NX), w[n_x:].reshape(self.N, NU)

    def pack(self, xs, us):
        return np.concatenate([np.asarray(xs).ravel(), np.asarray(us).ravel()])

    def rollout(self, x0, us):
        """Nominal states `(N + 1, 5)` of inputs `us: (N, 3)` from `x0`."""
        xs = [np.asarray(x0, float)]
        for u in us:
            xs.append(np.asarray(self.model(xs[-1], u)).ravel())
        return np.stack(xs)

    def cold_start(self, x0) -> Guess:
        """Zero inputs and their nominal rollout (jaxmpc's first guess too), zero multipliers."""
        us = np.zeros((self.N, NU))
        w = self.pack(self.rollout(x0, us), us)
        return Guess(w, np.zeros(self.nw), np.zeros(self.ng))

    def shift(self, solution: Guess, x0) -> Guess:
        """The previous solution one sample later: every stage block moves one forward (the
        last repeated), `x_0` becomes the measurement; multipliers shifted the same way."""

        def roll(v, n, rows):
            v = v.reshape(rows, n)
            return np.concatenate([v[1:], v[-1:]]).ravel()

        n_x = NX * (self.N + 1)
        xs, us = self.unpack(solution.w)
        xs = roll(xs, NX, self.N + 1).reshape(self.N + 1, NX)
        xs[0] = x0
        w = self.pack(xs, roll(us, NU, self.N))
        lx = solution.lam_x
        lam_x = np.concatenate([roll(lx[:n_x], NX, self.N + 1), roll(lx[n_x:], NU, self.N)])
        lam_x[:NX] = 0.0  # x_0 is unbounded
        lam_g = roll(solution.lam_g, NX, self.N + 1)
        return Guess(w, lam_x, lam_g)

    def solve(self, x0, x_ref_window, P, warm_start: Guess | None = None):
        """Solve OCP 1 from `x0: (5,)` with `x_ref_window: (N + 1, 5)` and `P: (5, 5)`.

        Returns `(u_plan: (N, 3), stats)`; `stats` holds `objective`, `xs: (N + 1, 5)`,
        `status` (IPOPT's return status), `success`, `iterations`, `time_s` (wall time of the
        `nlpsol` call) and `solution` (a `Guess`, for the next warm start).
        """
        x0 = np.asarray(x0, float).ravel()
        x_ref_window = np.asarray(x_ref_window, float)
        if x_ref_window.shape != (self.N + 1, NX):
            raise ValueError(f"x_ref_window must be ({self.N + 1}, {NX}), got {x_ref_window.shape}")
        guess = self.cold_start(x0) if warm_start is None else warm_start
        p = np.concatenate([x0, x_ref_window.ravel(), np.asarray(P, float).T.ravel()])
        start = time.perf_counter()
        sol = self.solver(
            x0=guess.w,
            lam_x0=guess.lam_x,
            lam_g0=guess.lam_g,
            p=p,
            lbx=self.lbw,
            ubx=self.ubw,
            lbg=self.g_zero,
            ubg=self.g_zero,
        )
        elapsed = time.perf_counter() - start
        st = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        xs, us = self.unpack(w)
        stats = {
            "objective": float(sol["f"]),
            "xs": xs,
            "status": st["return_status"],
            "success": bool(st["success"]),
            "iterations": int(st["iter_count"]),
            "time_s": elapsed,
            "solution": Guess(
                w, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel()
            ),
        }
        return us, stats

    def closed_loop(self, task, steps: int, disturbances=None, terminal_weight=None):
        """jaxmpc's ideal-MPC loop with IPOPT: at each sample measure `x`, solve OCP 1 with the
        reference rows `t .. t + N` (clamped at the last row), apply `u_0` to the exact plant
        `arm.exact_step(delta)(x, u, params) + w_t`.

        `terminal_weight(x_ref_N) -> P: (5, 5)` defaults to jaxmpc's `arm.joint_space_lqr`
        (data, computed once per distinct reference row). Returns a dict with `xs: (T + 1, 5)`,
        `us: (T, 3)`, `cost` (sum of stage costs `||x_t - xr_t||_Q^2 + ||u_t||_R^2`),
        `solve_times: (T,)` s, `iterations`, `objectives`, `statuses`, `loop_s`.
        """
        import jax

        from jaxmpc.arm import model as arm

        if not jax.config.jax_enable_x64:
            raise ValueError("closed_loop runs the exact plant in float64: enable jax_enable_x64")
        params = arm.ArmParams(np.asarray(self.lengths))
        plant = jax.jit(arm.exact_step(self.delta))
        reference = np.asarray(task.reference, float)
        w = np.zeros((steps, NX)) if disturbances is None else np.asarray(disturbances, float)
        if terminal_weight is None:
            terminal_weight = self.joint_space_terminal_weight
        # Data, prepared before the timer: the reference windows, their terminal weights (one
        # per distinct last row) and the compiled plant.
        windows, weights, cache = [], [], {}
        for t in range(steps):
            window = reference[np.minimum(t + np.arange(self.N + 1), reference.shape[0] - 1)]
            key = window[-1].tobytes()
            if key not in cache:
                cache[key] = np.asarray(terminal_weight(window[-1]), float)
            windows.append(window)
            weights.append(cache[key])
        x = np.asarray(task.x0, float)
        jax.block_until_ready(plant(x, np.zeros(NU), params))

        xs, us, times, iters, objs, statuses = [x], [], [], [], [], []
        solution = None
        start = time.perf_counter()
        for t in range(steps):
            guess = None if solution is None else self.shift(solution, x)
            u_plan, stats = self.solve(x, windows[t], weights[t], guess)
            solution = stats["solution"]
            u = np.clip(u_plan[0], -U_MAX, U_MAX)
            x = np.asarray(plant(x, u, params)) + w[t]
            xs.append(x)
            us.append(u)
            times.append(stats["time_s"])
            iters.append(stats["iterations"])
            objs.append(stats["objective"])
            statuses.append(stats["status"])
        loop_s = time.perf_counter() - start
        xs, us = np.stack(xs), np.stack(us)
        dx = xs[:-1] - reference[:steps]
        stage = np.einsum("ti,ij,tj->t", dx, self.Q, dx) + np.einsum("ti,ij,tj->t", us, self.R, us)
        return {
            "xs": xs,
            "us": us,
            "cost": float(np.sum(stage)),
            "stage_costs": stage,
            "solve_times": np.asarray(times),
            "iterations": np.asarray(iters),
            "objectives": np.asarray(objs),
            "statuses": statuses,
            "loop_s": loop_s,
        }

    def joint_space_terminal_weight(self, x_ref_N):
        """jaxmpc's terminal weight `arm.joint_space_lqr(x_ref_N[2:], ...).P` as numpy (data)."""
        import jax.numpy as jnp

        from jaxmpc.arm import model as arm

        params = arm.ArmParams(jnp.asarray(self.lengths, jnp.float64))
        theta = jnp.asarray(np.asarray(x_ref_N)[2:], jnp.float64)
        sol = arm.joint_space_lqr(
            theta, params, jnp.asarray(self.Q), jnp.asarray(self.R), self.delta
        )
        return np.asarray(sol.P)


def main(steps: int = 300):
    """Time both ideal-MPC loops on the reaching task (zero disturbance); one JSON row each."""
    import json

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxmpc.arm import tasks
    from jaxmpc.control import ideal_mpc
    from jaxmpc.experiments import metrics, report
    from jaxmpc.experiments.paper import closed_loop
    from jaxmpc.plants.analytic import analytic_arm_plant

    task = tasks.reaching_task(steps)
    setup = tasks.arm_setup(task.reference)
    Q, R = np.asarray(setup.params.Q), np.asarray(setup.params.R)
    peer = CasadiMPC(horizon=setup.spec.horizon, delta=setup.spec.delta, Q=Q, R=R)
    out = peer.closed_loop(task, steps)
    moving = out["solve_times"][1:100]  # the arm settles within ~10 s
    print(
        json.dumps(
            {
                "case": f"ideal_reaching_ipopt_N{peer.N}_T{steps}",
                "cost": out["cost"],
                "median_solve_ms": 1e3 * float(np.median(out["solve_times"])),
                "median_solve_moving_ms": 1e3 * float(np.median(moving)),
                "sum_solve_s": float(np.sum(out["solve_times"])),
                "loop_s": out["loop_s"],
                "median_iterations": float(np.median(out["iterations"])),
            }
        )
    )
    x0, w = jnp.asarray(task.x0), jnp.zeros((steps, NX))
    loop = closed_loop(ideal_mpc(setup.spec), analytic_arm_plant(setup.spec.delta))
    timing = report.time_call(loop, x0, w, setup.params, repeats=3)
    traj = loop(x0, w, setup.params)
    print(
        json.dumps(
            {
                "case": f"ideal_reaching_jaxmpc_N{setup.spec.horizon}_T{steps}",
                "cost": float(np.sum(metrics.stage_costs(traj, task.reference, Q, R))),
                "mean_solve_ms": 1e3 * timing["median_s"] / steps,
                "loop_s": timing["median_s"],
                "compile_s": timing["compile_s"],
                "median_iterations": float(np.median(np.asarray(traj.info.iterations))),
            }
        )
    )


if __name__ == "__main__":
    main()
