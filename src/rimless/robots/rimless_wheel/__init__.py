"""The rimless wheel (Section 2 of the paper): with a torso and a hip torque
(``rimless-torso``, the paper's robot) and without (``rimless``, the passive wheel whose
closed-form fixed point checks the tools).  Its mechanics are :mod:`rimless.model.mechanics`."""

from rimless.model import WalkerModel, register_robot
from rimless.params import PRESETS, Config, GroundParams, RobotParams, SimParams


def _torso(robot: RobotParams, ground: GroundParams) -> WalkerModel:
    return WalkerModel("rimless-torso", robot, ground)


def _passive(robot: RobotParams, ground: GroundParams) -> WalkerModel:
    return WalkerModel("rimless", robot, ground)


register_robot("rimless-torso", build=_torso,
               states=("theta1", "theta2", "dtheta1", "dtheta2"), actuated=True,
               basin_axes=("dtheta1", "theta2"),
               presets={name: PRESETS[name] for name in ("paper-2d", "paper-3d", "paper-3d-link")},
               summary="rimless wheel with a torso and a hip torque (the paper's robot)")
def _passive_preset() -> Config:
    # the paper-2d wheel without its torso rolling down a 0.1 rad slope, near its limit cycle
    return Config(model="rimless", controller="none", ground=GroundParams(slope=0.1),
                  sim=SimParams(x0=(-0.29, 1.9), steps=20))


register_robot("rimless", build=_passive, states=("theta1", "dtheta1"),
               presets={"passive-rimless": _passive_preset},
               summary="passive rimless wheel (the robot section's m1, l1, I1, n_legs)")
