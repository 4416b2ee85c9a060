"""Figures of a `validation.ValidationReport`: histograms with the bounds, deviation against m.

matplotlib is imported lazily (the core never needs it).
"""

import numpy as np


def plot_histograms(report, m=None, bins: int = 60):
    """One histogram of `||e_m||` per disturbance kind at step `m` (default `L`), with the
    paper's radius, the robust radius and the worst cases drawn. Returns the figure."""
    import matplotlib.pyplot as plt

    L = report.setup.us.shape[0]
    m = L if m is None else m
    kinds = list(report.sampled)
    fig, axes = plt.subplots(1, len(kinds), figsize=(4 * len(kinds), 3.2), squeeze=False)
    lines = {
        "paper radius": (float(report.bounds.paper[m]), "tab:red", "--"),
        "robust": (float(report.bounds.robust[m]), "tab:green", "-"),
        "linear worst": (float(report.linear.value[m]), "k", ":"),
        "nonlinear worst": (float(report.nonlinear.value[m]), "tab:purple", "-."),
    }
    for ax, kind in zip(axes[0], kinds, strict=True):
        ax.hist(report.sampled[kind][:, m], bins=bins, color="tab:blue", alpha=0.7)
        for label, (x, color, style) in lines.items():
            ax.axvline(x, color=color, linestyle=style, label=label)
        ax.set_title(f"{kind}, m = {m}")
        ax.set_xlabel("||x(t_k+m) - x*(t_k+m|t_k)||")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_deviation(report):
    """Largest deviation against `m` (sampled per kind, linear and nonlinear worst case)
    with the paper's and the robust radius. Returns the figure."""
    import matplotlib.pyplot as plt

    L = report.setup.us.shape[0]
    ms = np.arange(L + 1)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(ms, report.bounds.paper, "r--", label="paper radius m eta")
    ax.plot(ms, report.bounds.robust, "g-", label="robust")
    ax.plot(ms, report.bounds.linear, "g:", label="norm radius (no remainder)")
    ax.plot(ms, report.linear.value, "k.", label="linear worst case (exact)")
    ax.plot(ms, report.nonlinear.value, "m+", label="nonlinear worst case (Adam)")
    for kind, dev in report.sampled.items():
        ax.plot(ms, dev.max(axis=0), alpha=0.6, label=f"max sampled {kind}")
    ax.set_xlabel("m (samples ahead)")
    ax.set_ylabel("deviation")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_linearization(report, bins: int = 60):
    """Histograms of the sampled linearization remainder and Hessian norms with their bounds."""
    import matplotlib.pyplot as plt

    lin, h = report.linearization, report.hessian
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.2))
    a.hist(lin.errors, bins=bins, alpha=0.7)
    a.axvline(lin.taylor, color="g", label="Taylor 1/2 eta_H (dx^2 + du^2)")
    a.axvline(
        lin.eta_2_paper_no_omega, color="orange", linestyle="--", label="paper eta_2, Omega=0"
    )
    a.axvline(lin.eta_2_paper, color="r", linestyle="--", label="paper eta_2, Omega=c")
    a.set_xlabel("||F(x,u) - (A x + B u + c)||")
    a.legend(fontsize=7)
    b.hist(h.rk4, bins=bins, alpha=0.6, label="RK4")
    b.hist(h.euler, bins=bins, alpha=0.6, label="Euler")
    b.axvline(h.eta_H, color="g", label="eta_H (estimate, RK4)")
    b.axvline(h.euler_proven, color="k", linestyle=":", label="arm_hessian_bound (Euler)")
    b.set_xlabel("||H(x,u)||")
    b.legend(fontsize=7)
    fig.tight_layout()
    return fig
