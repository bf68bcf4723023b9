"""The 3D robot of Section 5 and its world, built with ``mujoco.MjSpec``.

Frames: x is the walking direction, y lateral (to the left), z up.  A positive rotation about +y
tips +z towards +x, so "positive forward" angles of the 2D model (paper notes, Model) are rotations
about +y.

Bodies:

* ``wheel`` (free joint): the two parallel rimless wheels and the hub that joins them, one rigid
  body of mass m1 whose inertia is set explicitly (Table V): I1 about the hub axis (y) and, about
  x and z, I1/2 (perpendicular-axis theorem for a planar wheel) plus m1 (s/2)^2 for two rims of
  half the mass each at y = +-s/2 (s = ``rim_spacing``).  Each rim has ``n_legs`` spokes; spoke k
  points at angle k alpha about +y from straight down.  Only a sphere of ``foot_radius`` at each
  spoke tip makes contact with the ground (centre at l1 - r from the hub, so the hub is l1 above
  the ground when a spoke stands vertical); the spokes are visual only.  The hub cylinder does
  collide, so that "hub touching the ground" is a detectable fall.
* ``torso`` on the hinge ``hip`` (axis y, at the hub): a box of length l2 along its own z and
  thickness from I2 = m2 (l2^2 + b^2) / 12, its centre of mass at d from the hub, mass m2 and
  inertia I2 about its own centre of mass (pitch), set explicitly.  It collides with the ground
  (a fall), never with the wheel (parent and child bodies are not tested by MuJoCo).
* motor ``hip`` on the hinge: gear 1, control range +-``torque_limit``.  It applies +u to the
  torso and -u to the wheel, the paper's S = [-1, 1]^T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from rimless.params import Config
from rimless.sim3d.terrain import Heightfield, make_terrain

GROUND_GROUP = 0  # geom group of the ground (for mj_ray)
ROBOT_CONTACT = 1  # contype/conaffinity bit of robot contact geoms
GROUND_CONTACT = 2  # contype/conaffinity bit of the ground


@dataclass(frozen=True)
class Robot3D:
    """A compiled 3D world and the ids the loop, estimator and renderer need.

    ``foot_spoke[g]`` is the spoke index of geom g if it is a foot sphere, else -1;
    ``fall_geom[g]`` marks the hub and torso geoms (touching the ground is a fall).
    ``spoke_angle[k]`` = k alpha is the angle of spoke k in the wheel frame about +y.
    """

    model: mujoco.MjModel
    terrain: Heightfield
    config: Config
    wheel_body: int
    torso_body: int
    hip_joint_qpos: int
    hip_joint_qvel: int
    actuator: int
    ground_geom: int
    foot_spoke: np.ndarray
    fall_geom: np.ndarray
    spoke_angle: np.ndarray
    foot_offset: float  # hub to foot-sphere centre [m]

    @property
    def n_legs(self) -> int:
        return len(self.spoke_angle)


def _quat_from_xyaxes(x: list[float], y: list[float]) -> list[float]:
    """Orientation whose frame has the given x axis and (orthogonalised) y axis."""
    ex = np.asarray(x, float) / np.linalg.norm(x)
    ey = np.asarray(y, float) - np.dot(y, ex) * ex
    ey /= np.linalg.norm(ey)
    mat = np.column_stack([ex, ey, np.cross(ex, ey)])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat.tolist()


def torso_thickness(robot) -> float:
    """Thickness b of the box torso with I2 = m2 (l2^2 + b^2) / 12 (Section 5.1: "the body is
    rectangular"); a thin plate when I2 is smaller than a rod's."""
    if robot.m2 <= 0.0:
        return 0.02
    b2 = 12.0 * robot.I2 / robot.m2 - robot.l2 ** 2
    return math.sqrt(b2) if b2 > 0.0 else 0.02


def build_spec(config: Config, terrain: Heightfield | None = None, *,
               texture: np.ndarray | None = None) -> mujoco.MjSpec:
    """The world of ``config`` as an editable :class:`mujoco.MjSpec` (not compiled);
    ``texture``: an RGB image (rows along y) laid once over a heightfield ground instead of
    the checker (:func:`rimless.sim3d.terrain.relief_texture`; no effect on the physics)."""
    r, mj = config.robot, config.mujoco
    terrain = make_terrain(mj) if terrain is None else terrain
    spec = mujoco.MjSpec()
    spec.modelname = "rimless3d"
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.autolimits = True
    spec.option.timestep = mj.timestep
    spec.option.gravity = [0.0, 0.0, -r.g]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    spec.visual.quality.shadowsize = 2048

    solref = [mj.solref_timeconst, mj.solref_dampratio]
    solimp = [mj.solimp_dmin, mj.solimp_dmax, mj.solimp_width, 0.5, 2.0]
    friction = [mj.friction, 0.005, 0.0001]

    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    world = spec.worldbody
    light = world.add_light()
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.pos = [0.0, -1.0, 3.0]
    light.dir = [0.3, 0.5, -1.0]
    light.castshadow = True
    sky = spec.add_texture()
    sky.name = "sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1 = [0.55, 0.7, 0.9]
    sky.rgb2 = [0.95, 0.95, 1.0]
    sky.width = sky.height = 256

    tex = spec.add_texture()
    tex.name = "grid"
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    tex.rgb1 = [0.45, 0.55, 0.45]
    tex.rgb2 = [0.6, 0.7, 0.6]
    tex.width = tex.height = 256
    mat = spec.add_material()
    mat.name = "ground"
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    mat.texrepeat = [1.0 / 0.2, 1.0 / 0.2]  # 0.2 m checker squares
    mat.texuniform = True

    ground = world.add_geom()
    ground.name = "ground"
    ground.material = "ground"
    ground.group = GROUND_GROUP
    ground.contype, ground.conaffinity = GROUND_CONTACT, ROBOT_CONTACT
    ground.friction = friction
    ground.condim = mj.condim
    ground.solref, ground.solimp = solref, solimp
    if terrain.is_flat:
        ground.type = mujoco.mjtGeom.mjGEOM_PLANE
        ground.size = [0.0, 0.0, 0.05]  # infinite plane
    else:
        h = terrain.heights
        lo, hi = float(h.min()), float(h.max())
        span = max(hi - lo, 1e-6)
        hf = spec.add_hfield()
        hf.name = "terrain"
        hf.nrow, hf.ncol = h.shape
        # size: x half-length, y half-width, elevation range, base depth below the lowest point
        hf.size = [0.5 * terrain.length, 0.5 * terrain.width, span, 0.05]
        hf.userdata = ((h - lo) / span).astype(np.float32).ravel().tolist()
        ground.type = mujoco.mjtGeom.mjGEOM_HFIELD
        ground.hfieldname = "terrain"
        if texture is not None:  # an image over the whole field (the renders of hills)
            img = texture
            rt = spec.add_texture()
            rt.name = "relief"
            rt.type = mujoco.mjtTexture.mjTEXTURE_2D
            rt.height, rt.width, rt.nchannel = img.shape
            rt.data = np.flipud(img).tobytes()  # the texture's first row is the field's +y edge
            rm = spec.add_material()
            rm.name = "relief"
            rm.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "relief"
            rm.texrepeat = [1.0, 1.0]  # once over the whole field
            rm.texuniform = False
            ground.material = "relief"
        ground.pos = [terrain.x0 + 0.5 * terrain.length, terrain.y0 + 0.5 * terrain.width, lo]

    # ---- wheel: hub and two rims, one rigid body on a free joint
    alpha = r.inter_leg_angle
    half = 0.5 * mj.rim_spacing
    rf = mj.foot_radius
    foot_offset = r.l1 - rf
    wheel = world.add_body()
    wheel.name = "wheel"
    wheel.pos = [0.0, 0.0, r.l1]
    wheel.mass = r.m1
    wheel.inertia = [0.5 * r.I1 + r.m1 * half ** 2, r.I1, 0.5 * r.I1 + r.m1 * half ** 2]
    wheel.ipos = [0.0, 0.0, 0.0]
    wheel.explicitinertial = True
    fj = wheel.add_freejoint()
    fj.name = "base"
    hub = wheel.add_geom()
    hub.name = "hub"
    hub.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    hub.fromto = [0.0, -half, 0.0, 0.0, half, 0.0]
    hub.size = [0.012, 0.0, 0.0]
    hub.rgba = [0.3, 0.3, 0.3, 1.0]
    hub.contype, hub.conaffinity = ROBOT_CONTACT, GROUND_CONTACT
    for side, y in (("L", half), ("R", -half)):
        for k in range(r.n_legs):
            a = k * alpha
            tip = [-math.sin(a) * foot_offset, y, -math.cos(a) * foot_offset]
            spoke = wheel.add_geom()
            spoke.name = f"spoke{side}{k}"
            spoke.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            spoke.fromto = [0.0, y, 0.0, *tip]
            spoke.size = [0.004, 0.0, 0.0]
            spoke.contype = spoke.conaffinity = 0  # visual only
            spoke.group = 1
            spoke.rgba = [0.75, 0.2, 0.15, 1.0] if k == 0 else [0.6, 0.6, 0.65, 1.0]
            foot = wheel.add_geom()
            foot.name = f"foot{side}{k}"
            foot.type = mujoco.mjtGeom.mjGEOM_SPHERE
            foot.pos = tip
            foot.size = [rf, 0.0, 0.0]
            foot.rgba = [0.15, 0.15, 0.15, 1.0]
            foot.contype, foot.conaffinity = ROBOT_CONTACT, GROUND_CONTACT
            foot.friction = friction
            foot.condim = mj.condim
            foot.solref, foot.solimp = solref, solimp

    # ---- torso on the hip hinge at the hub
    torso = wheel.add_body()
    torso.name = "torso"
    torso.pos = [0.0, 0.0, 0.0]
    torso.mass = max(r.m2, 1e-6)
    # I2 about the torso's centre of mass is the pitch (y) inertia; the other two are those of
    # the same box (they only matter for roll and yaw).
    b = torso_thickness(r)
    w = max(mj.rim_spacing - 4 * rf - 0.02, 0.01)
    torso.inertia = [max(r.m2, 1e-6) * (r.l2 ** 2 + w ** 2) / 12.0, max(r.I2, 1e-9),
                     max(r.m2, 1e-6) * (b ** 2 + w ** 2) / 12.0]
    torso.ipos = [0.0, 0.0, r.d]
    torso.explicitinertial = True
    hip = torso.add_joint()
    hip.name = "hip"
    hip.type = mujoco.mjtJoint.mjJNT_HINGE
    hip.axis = [0.0, 1.0, 0.0]
    hip.pos = [0.0, 0.0, 0.0]
    box = torso.add_geom()
    box.name = "torso"
    box.type = mujoco.mjtGeom.mjGEOM_BOX
    box.size = [0.5 * b, 0.5 * w, 0.5 * r.l2]
    box.pos = [0.0, 0.0, r.d]  # the box's centre is its centre of mass
    box.rgba = [0.2, 0.35, 0.7, 1.0]
    box.contype, box.conaffinity = ROBOT_CONTACT, GROUND_CONTACT

    act = spec.add_actuator()
    act.name = "hip"
    act.target = "hip"
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    act.gear = [1.0, 0, 0, 0, 0, 0]
    act.ctrlrange = [-mj.torque_limit, mj.torque_limit]
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE

    # In the wheel body with mode "trackcom": a fixed world-frame offset from the robot's
    # centre of mass, a fixed orientation, so the view follows without pitching with the wheel.
    cam = wheel.add_camera()
    cam.name = "follow"
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    cam.pos = [0.0, -1.0, 0.25]
    cam.quat = _quat_from_xyaxes([1.0, 0.0, 0.0], [0.0, 0.25, 1.0])
    # the same, from farther and higher (looking down at 27 degrees): relief shows
    wide = wheel.add_camera()
    wide.name = "wide"
    wide.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    wide.pos = [0.0, -1.8, 0.9]
    wide.quat = _quat_from_xyaxes([1.0, 0.0, 0.0], [0.0, 0.5, 1.0])
    return spec


def build_robot(config: Config, terrain: Heightfield | None = None, *,
                texture: np.ndarray | None = None) -> Robot3D:
    """Compile the world of ``config`` (see the module docstring; ``texture`` as in
    :func:`build_spec`)."""
    terrain = make_terrain(config.mujoco) if terrain is None else terrain
    spec = build_spec(config, terrain, texture=texture)
    model = spec.compile()
    n_legs = config.robot.n_legs
    foot_spoke = -np.ones(model.ngeom, dtype=np.int64)
    fall_geom = np.zeros(model.ngeom, dtype=bool)
    for side in "LR":
        for k in range(n_legs):
            foot_spoke[model.geom(f"foot{side}{k}").id] = k
    fall_geom[model.geom("hub").id] = True
    fall_geom[model.geom("torso").id] = True
    hip = model.joint("hip")
    return Robot3D(
        model=model, terrain=terrain, config=config, wheel_body=model.body("wheel").id,
        torso_body=model.body("torso").id, hip_joint_qpos=int(hip.qposadr[0]),
        hip_joint_qvel=int(hip.dofadr[0]), actuator=model.actuator("hip").id,
        ground_geom=model.geom("ground").id, foot_spoke=foot_spoke, fall_geom=fall_geom,
        spoke_angle=np.arange(n_legs) * config.robot.inter_leg_angle,
        foot_offset=config.robot.l1 - config.mujoco.foot_radius)
