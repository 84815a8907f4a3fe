"""Seeded simulators with ground truth (numpy only).

Two families:

* :func:`switched_linear_system`: the paper's synthetic 2-regime switched linear system
  (section 5.1, Fig. 2) with observation noise, spurious inserted regimes and inserted loops.
* :func:`simulate_task`: bimanual dVRK-like surgical demonstrations ("suturing",
  "needle_passing", "circle_cutting") as a sequence of sub-task regimes, each a smooth
  minimum-jerk motion of the arms, with grasp / penetration / jaw signals, JIGSAWS-like gesture
  labels and operator skill (speed, jitter, retries as loops, spurious pauses);
  :func:`with_setup` gives one as recorded on another robot set-up.

Everything is driven by one ``numpy.random.Generator`` built from ``seed``: the same arguments
give the same arrays, bit for bit.

The modules, leaves first (each imports only those before it):

* :mod:`~tsc.synthetic.switched`: the paper's switched linear system.
* :mod:`~tsc.synthetic.tasks`: arm names, tasks, gesture vocabulary, :func:`task_steps`.
* :mod:`~tsc.synthetic.skills`: operator skill parameters and rosters.
* :mod:`~tsc.synthetic.motion`: minimum-jerk time scaling, Bezier paths, quaternion slerp.
* :mod:`~tsc.synthetic.plans`: each task's script as a plan of sub-task steps, with retries.
* :mod:`~tsc.synthetic.render`: a plan made into per-frame arm streams and ground truth.
* :mod:`~tsc.synthetic.surgical`: :class:`SurgicalDemo` and :func:`simulate_task`.
* :mod:`~tsc.synthetic.robot_setup`: :func:`with_setup`, the set-up perturbation.

Import the public names from ``tsc.synthetic`` itself; the modules are its implementation.
"""

from tsc.synthetic.robot_setup import with_setup
from tsc.synthetic.skills import DEFAULT_OPERATORS, SKILLS
from tsc.synthetic.surgical import SurgicalDemo, simulate_task
from tsc.synthetic.switched import SwitchedSystemData, switched_linear_system
from tsc.synthetic.tasks import GESTURES, LEFT_ARM, RIGHT_ARM, SIM_ARMS, TASKS, task_steps

__all__ = [
    "DEFAULT_OPERATORS",
    "GESTURES",
    "LEFT_ARM",
    "RIGHT_ARM",
    "SIM_ARMS",
    "SKILLS",
    "TASKS",
    "SurgicalDemo",
    "SwitchedSystemData",
    "simulate_task",
    "switched_linear_system",
    "task_steps",
    "with_setup",
]
