"""Plants the controllers drive: the analytic arm and (lazily imported) MuJoCo/MJX models."""

from .base import Plant as Plant
