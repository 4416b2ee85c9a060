"""Monte Carlo validation of the error tubes on the paper's arm, with a verdict table.

`run_validation(sizes)` runs the experiments (sampled, exact linear and nonlinear worst-case
deviations, the linearization remainder and Hessian norms, the closed-loop constraint Monte
Carlo) and returns a `ValidationReport`; `verdict_table` turns it into rows (bound, holds /
fails, margin, samples) and `write_outputs` into `verdict.{json,md}`. `jaxmpc validate` (or
`python -m jaxmpc.validation`) is the command line; `jaxmpc.validation.plots` draws the report.
"""

from .report import counterexample as counterexample
from .report import plain_summary as plain_summary
from .report import summary as summary
from .report import to_markdown as to_markdown
from .report import verdict_summary as verdict_summary
from .report import verdict_table as verdict_table
from .report import write_outputs as write_outputs
from .run import KINDS as KINDS
from .run import Sizes as Sizes
from .run import ValidationReport as ValidationReport
from .run import run_validation as run_validation

__all__ = [
    "KINDS",
    "Sizes",
    "ValidationReport",
    "counterexample",
    "plain_summary",
    "run_validation",
    "summary",
    "to_markdown",
    "verdict_summary",
    "verdict_table",
    "write_outputs",
]
