"""Set-up perturbations: :func:`with_setup` gives the same demonstration as recorded on
another robot set-up (arm bases shifted, tools mounted at another orientation)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from tsc.synthetic.surgical import SurgicalDemo


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def with_setup(
    demo: SurgicalDemo,
    rng: np.random.Generator,
    shift_m: tuple[float, float] = (0.03, 0.08),
    rotation_deg: tuple[float, float] = (20.0, 40.0),
) -> SurgicalDemo:
    """The same demonstration recorded on another robot set-up (another site, another
    docking of the patient cart): every arm's base moved by an offset of a random length in
    ``shift_m`` (m) and direction, and each tool's orientation rotated by a random angle in
    ``rotation_deg`` about a random axis (an instrument mounted differently). The motion,
    timing, gestures and true transitions are unchanged."""
    arms = {}
    for arm, streams in demo.arms.items():
        shift = _random_unit(rng) * rng.uniform(*shift_m)
        turn = Rotation.from_rotvec(_random_unit(rng) * np.deg2rad(rng.uniform(*rotation_deg)))
        q = (Rotation.from_quat(streams["orientation"]) * turn).as_quat()
        arms[arm] = {**streams, "position": streams["position"] + shift, "orientation": q}
    return replace(demo, arms=arms)
