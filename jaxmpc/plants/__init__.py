"""Plants the controllers drive: the analytic arm and (lazily imported) MuJoCo/MJX models."""

from ..plant import Plant as Plant
from ..plant import additive_plant as additive_plant
