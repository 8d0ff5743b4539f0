"""The stance of a standing robot, as a surface calibration stores it (`calibration.surfaces.Stance`).

{H} is latched at every activation from the feet and the IMU heading, so a calibration holds
only while the robot stands as it did when it was measured. `stance_of` computes that stance
from one `RobotState` (IMU heading; the left sole relative to the right from the encoders):
the surface probe stores it with its measurement, and a run compares it with the stance at
activation (`calibration.surfaces.check_stance`). Proprioception only: no simulator import.
"""

from __future__ import annotations

import numpy as np

from calibration.surfaces import Stance
from hal.robot.description import quat_to_matrix
from hal.robot.pinocchio_model import RobotKinematics
from hal.types import RobotState
from policies.bracing import state_in_H
from policies.wbkr import yaw_of

SimPlacement = tuple[tuple[float, float], float]
"""((x, y) foot midpoint [m], heading [rad]) of the sim's configured placement."""


def stance_of(kin: RobotKinematics, state: RobotState, *, sim_placement: SimPlacement | None = None) -> Stance:
    """The stance of `state`: IMU heading, left sole minus right sole in {H}, their relative yaw.

    Args:
        kin: the robot's kinematics (its data is overwritten: FK of `state` in {H}).
        state: a state of the standing robot.
        sim_placement: in the sim, the configured placement ((x, y), yaw), stored in
            `Stance.sim_base_xy` / `Stance.sim_yaw_rad` (a different placement is a different {H}).
    """
    yaw = yaw_of(quat_to_matrix(state.imu_quat))
    qp = state_in_H(kin, np.asarray(state.q), np.asarray(state.imu_quat), yaw)
    kin.forward(qp)
    left, right = kin.sole_frame_ids
    L, R = kin.data.oMf[left], kin.data.oMf[right]
    off = L.translation - R.translation
    xy, sim_yaw = (None, None) if sim_placement is None else sim_placement
    return Stance(
        heading_rad=yaw,
        feet_offset_m=(float(off[0]), float(off[1]), float(off[2])),
        feet_yaw_rad=yaw_of(R.rotation.T @ L.rotation),
        sim_base_xy=None if xy is None else (float(xy[0]), float(xy[1])),
        sim_yaw_rad=None if sim_yaw is None else float(sim_yaw),
    )
