"""What the surgical simulator knows: the arms it drives, the tasks, the JIGSAWS gesture
vocabulary and each task's canonical sub-task steps (:func:`task_steps`, which the
demonstrations' ``regimes`` index)."""

from __future__ import annotations

# Arm names as the dVRK calls them. ``tsc`` may not import ``schemas`` (DESIGN.md), so the
# two patient-side arms the simulator drives are named here.
RIGHT_ARM = "PSM1"
LEFT_ARM = "PSM2"
SIM_ARMS: tuple[str, str] = (RIGHT_ARM, LEFT_ARM)
TASKS: tuple[str, ...] = ("suturing", "needle_passing", "circle_cutting")

# JIGSAWS gesture vocabulary (Gao et al. 2014), the subset the simulated tasks use.
GESTURES: dict[str, str] = {
    "G1": "Reaching for needle with right hand",
    "G2": "Positioning needle",
    "G3": "Pushing needle through tissue",
    "G4": "Transferring needle from left to right",
    "G5": "Moving to center with needle in grip",
    "G6": "Pulling suture with left hand",
    "G8": "Orienting needle",
    "G11": "Dropping suture at end and moving to end points",
}


def task_steps(task: str) -> list[tuple[str, str]]:
    """The canonical sub-task steps of a task as ``(name, gesture)``; ``regimes`` index it."""
    if task in ("suturing", "needle_passing"):
        steps = [("reach_needle", "G1")]
        for k in range(4):
            steps += [(f"position_{k + 1}", "G2"), (f"push_{k + 1}", "G3"),
                      (f"pull_{k + 1}", "G6")]
            if k < 3:
                steps.append((f"transfer_{k + 1}", "G4"))
        steps.append(("drop_and_end", "G11"))
        return steps
    if task == "circle_cutting":
        return [("approach", "G1"), ("notch", "G3"), ("cut_clockwise", "G5"),
                ("cross_over", "G8"), ("cut_counterclockwise", "G5"), ("connect", "G3"),
                ("retract", "G11")]
    raise ValueError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")
