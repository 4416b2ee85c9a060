"""The controllers as pure `init` / `step` pairs (`base.Controller`): the ideal MPC, the
time-triggered MPC and the robust tube-based smooth MPC, and what they share."""

from .base import Controller as Controller
from .base import Monitor as Monitor
from .base import StepFault as StepFault
from .base import StepInfo as StepInfo
from .base import safe_input as safe_input
from .base import stop_shift as stop_shift
from .base import warm_start as warm_start
from .ideal import IdealState as IdealState
from .ideal import ideal_mpc as ideal_mpc
from .smooth import Plan as Plan
from .smooth import SmoothState as SmoothState
from .smooth import ancillary_gain as ancillary_gain
from .smooth import smooth_mpc as smooth_mpc
from .tightening import TUBES as TUBES
from .tightening import Tightening as Tightening
from .tightening import rollout_with_feedback as rollout_with_feedback
from .tightening import tightening as tightening
from .time_triggered import TimeTriggeredState as TimeTriggeredState
from .time_triggered import time_triggered_mpc as time_triggered_mpc

__all__ = [
    "TUBES",
    "Controller",
    "IdealState",
    "Monitor",
    "Plan",
    "SmoothState",
    "StepFault",
    "StepInfo",
    "Tightening",
    "TimeTriggeredState",
    "ancillary_gain",
    "ideal_mpc",
    "rollout_with_feedback",
    "safe_input",
    "smooth_mpc",
    "stop_shift",
    "tightening",
    "time_triggered_mpc",
    "warm_start",
]
