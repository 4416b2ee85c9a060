"""The experiments at the edge of the library: the paper's Section V and what we add to it.

* `paper`: the reaching and tracking tasks with the three controllers, timed (`run_task`), and
  the paper's Table I like for like (`table_one`);
* `seeds`: the same closed loops over many disturbance seeds, with solve statuses;
* `montecarlo`: vmapped constraint Monte Carlo of the smooth MPC;
* `faults`: the fault campaign; `realtime`: delays from this machine's solve times;
* `mjx`: the MuJoCo/MJX closed loops (imports MuJoCo); `plots`: the arm's figures (matplotlib);
* `metrics`: per-episode metrics; `report_run`: a table (`summary`) and a figure (`plot_run`)
  of closed loops on any plant.

Tables and timings are written by `jaxmpc.report`; the command lines are `jaxmpc.cli`.
"""

from .metrics import episode_metrics as episode_metrics
from .montecarlo import batched_closed_loop as batched_closed_loop
from .montecarlo import constraint_monte_carlo as constraint_monte_carlo
from .paper import CONTROLLERS as CONTROLLERS
from .paper import PAPER_DELAYS as PAPER_DELAYS
from .paper import make_controller as make_controller
from .paper import run_task as run_task
from .paper import table_one as table_one
from .report_run import RunSummary as RunSummary
from .report_run import plot_run as plot_run
from .report_run import summary as summary
from .seeds import seed_statistics as seed_statistics

__all__ = [
    "CONTROLLERS",
    "PAPER_DELAYS",
    "batched_closed_loop",
    "constraint_monte_carlo",
    "episode_metrics",
    "make_controller",
    "run_task",
    "RunSummary",
    "plot_run",
    "seed_statistics",
    "summary",
    "table_one",
]
