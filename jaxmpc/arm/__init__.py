"""The paper's planar 3-joint arm (a UR5 with joints 1, 5, 6 locked): model, tasks, setup.

`jaxmpc.arm.model` holds the kinematics, the paper's constants and the arm-specific bounds;
`jaxmpc.arm.tasks` the reaching and tracking tasks and `arm_setup`, which builds the
`MPCSpec` and `MPCParams` of a reference.
"""

from .model import NU as NU
from .model import NX as NX
from .model import ArmParams as ArmParams
from .model import exact_step as exact_step
from .model import forward_kinematics as forward_kinematics
from .model import inverse_kinematics as inverse_kinematics
from .model import paper_limits as paper_limits
from .model import paper_params as paper_params
from .model import paper_weights as paper_weights
from .model import planar_tip as planar_tip
from .model import vector_field as vector_field
from .tasks import ArmSetup as ArmSetup
from .tasks import Task as Task
from .tasks import arm_setup as arm_setup
from .tasks import make_task as make_task
from .tasks import reaching_task as reaching_task
from .tasks import tracking_task as tracking_task

__all__ = [
    "NU",
    "NX",
    "ArmParams",
    "ArmSetup",
    "Task",
    "arm_setup",
    "exact_step",
    "forward_kinematics",
    "inverse_kinematics",
    "make_task",
    "paper_limits",
    "paper_params",
    "paper_weights",
    "planar_tip",
    "reaching_task",
    "tracking_task",
    "vector_field",
]
