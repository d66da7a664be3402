"""The MuJoCo model of DyRET, built as a mujoco.MjSpec from common.hardware (no copied numbers).

World frame = body frame at rest: x right, y forward, z up, in m (geometry is in mm, divided here).
Per leg: coxa hinge about +y (forward), femur and tibia hinges about -x (lateral), which is exactly
the FK of common/kinematics: all-zero angles = leg straight down, positive coxa moves the foot to
-x, positive femur moves it to -y. Femur and tibia extensions are slide joints along the leg
(positive = longer, m) held by stiff position actuators. Only the foot spheres (through the surface's
contact pairs) and the chassis touch the floor (legs pass through each other, as the controller
never self-collides in practice). Textured surfaces add a height field (texture_elevation), whose
data each evaluation redraws from its seed in its own model copy (sim_agent.randomize).

Backlash (an option, off by default: `build(surface, backlash_deg)`): each servo hinge gets a second,
unactuated hinge on the same axis in the same body (MuJoCo composes them in series: the servo's
output, then the link), free within +-backlash/2 (its joint range is the dead band) with a little
damping. Off, the model has no such joints (and stays bit-identical to the model of record).

Actuator order: the 12 joints in geometry.JOINT_NAMES order, then the 8 extensions in
geometry.ACTUATOR_NAMES order. Sensor order: accelerometer (3), gyro (3), framequat (4) at the IMU
site, then framepos (3) of the motion-capture marker (same point, the body centre), then each servo's
actuator force (12) and hinge velocity (12), JOINT_NAMES order, for its electrical power (common.energy).
Sensors only read the state: they change nothing of the physics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import mujoco
import numpy as np

from common import geometry as geo
from common import hardware as hw

from . import pile_drag
from .surfaces import Surface

TIMESTEP_S = 0.002
MM = 1e-3

# Servo model (docs/sim.md "The model"): a proportional position drive saturating at the servo's stall torque (the
# Dynamixel's PWM at its limit), plus the motor's back-EMF as joint damping stall / no-load speed
# (back_emf_damping), so a saturated servo follows the torque-speed line
# torque = stall x (1 - speed / no-load speed) of common.hardware at 12 V. Armature = reflected rotor
# inertia of a ~200:1 gearbox, which also keeps the stiff servos stable at 2 ms. The gain is
# randomized per evaluation (runner.Randomization.servo_gain).
SERVO_KP_NM_PER_RAD = 40.0
SERVO_ARMATURE = 0.01  # kg m^2
SERVO_DAMPING = 0.05  # N m s / rad, gearbox friction (added to the back-EMF damping)
# Backlash: the free hinge between a servo's output and its link (only with backlash_deg > 0).
BACKLASH_MAX_DEG = 10.0  # of play per joint; the MX servos' gearboxes have well under 1 deg
PLAY_ARMATURE = 1e-4  # kg m^2: the link's own inertia carries it; a little keeps 2 ms steps stable
PLAY_DAMPING = 0.02  # N m s / rad, friction in the play
# Leg-length actuators: lead screws, effectively rigid under the robot's weight.
EXTENSION_KP_N_PER_M = 50000.0
EXTENSION_FORCE_N = 400.0
EXTENSION_ARMATURE = 0.5  # kg
EXTENSION_DAMPING = 50.0  # N s / m (the Gazebo model's prismatic damping)

N_SERVOS = len(geo.JOINT_NAMES)
N_EXTENSIONS = len(geo.ACTUATOR_NAMES)
SENSOR_ACC = slice(0, 3)
SENSOR_GYRO = slice(3, 6)
SENSOR_QUAT = slice(6, 10)
SENSOR_POS = slice(10, 13)
SENSOR_DRIVE = slice(13, 13 + N_SERVOS)  # each servo's actuator force (its drive torque), N m
SENSOR_SERVO_VEL = slice(13 + N_SERVOS, 13 + 2 * N_SERVOS)  # each servo hinge's velocity, rad/s
N_SENSORS = 13 + 2 * N_SERVOS


def _g6(x: float) -> float:
    """x as the model's MJCF text first wrote it (6 significant digits): the spec keeps those
    roundings so the compiled model stays bit-identical to that MJCF (tests/sim_agent/test_walk_golden.py
    pins the evaluations bit for bit)."""
    return float(f"{x:.6g}")


def _g12(*v: float) -> list[float]:
    """Values as the MJCF text wrote them with 12 significant digits (see _g6)."""
    return [float(f"{x:.12g}") for x in v]


_VISUAL = dict(contype=0, conaffinity=0, group=1)  # drawn, never touching anything
_CAPSULE, _BOX, _SPHERE = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE
_HINGE, _SLIDE = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE


def _servo_damping(joint: str) -> list[float]:
    return [SERVO_DAMPING + back_emf_damping(geo.JOINT_NAMES.index(joint)), 0, 0]


def check_backlash(backlash_deg: float) -> float:
    """backlash_deg (deg of play per joint) if it is a number in 0..BACKLASH_MAX_DEG; else ValueError."""
    if isinstance(backlash_deg, bool) or not isinstance(backlash_deg, (int, float)) or not (
            math.isfinite(backlash_deg) and 0 <= backlash_deg <= BACKLASH_MAX_DEG):
        raise ValueError(f"backlash must be 0..{BACKLASH_MAX_DEG:g} deg of play per joint, got {backlash_deg!r}")
    return float(backlash_deg)


def _add_play(body: mujoco.MjsBody, joint: str, axis: list[float], backlash_rad: float) -> None:
    """The backlash of `joint`: a free hinge after it on the same axis, within +-backlash_rad/2."""
    if backlash_rad > 0:
        body.add_joint(name=f"{joint}_play", type=_HINGE, axis=axis, range=[-backlash_rad / 2, backlash_rad / 2],
                       armature=PLAY_ARMATURE, damping=[PLAY_DAMPING, 0, 0])


def _add_leg(trunk: mujoco.MjsBody, leg: str, backlash_rad: float = 0.0) -> None:
    hip = geo.HIP_POSITIONS_MM[leg] * MM
    l01 = geo.COXA_TO_FEMUR_MM * MM
    lf = geo.FEMUR_MIN_MM * MM
    lt = geo.TIBIA_MIN_MM * MM
    r = geo.FOOT_RADIUS_MM * MM
    hinge_range = _g12(-geo.JOINT_LIMIT_RAD, geo.JOINT_LIMIT_RAD)
    # Masses (URDF): the coxa MX-64 sits on the chassis (in the trunk); the coxa link carries its
    # FR05 bracket and the femur MX-106; the femur link its FR08 bracket, the upper extension motor
    # and the inner extender; the sliding femur part the outer extender and the tibia MX-106; the
    # tibia link likewise; the sliding tibia part the outer extender and the foot.
    femur_mass = geo.MASS_BRACKET_FR08_KG + geo.MASS_EXTENSION_MOTOR_KG + geo.MASS_FEMUR_EXTENDER_KG[0]
    tibia_mass = geo.MASS_BRACKET_FR08_KG + geo.MASS_EXTENSION_MOTOR_KG + geo.MASS_TIBIA_EXTENDER_KG[0]
    servo_box = [0.02, 0.018, 0.025]

    coxa = trunk.add_body(name=f"{leg}_coxa", pos=_g12(*hip))
    coxa.add_joint(name=f"{leg}_coxa", type=_HINGE, damping=_servo_damping(f"{leg}_coxa"), axis=[0, 1, 0],
                   range=hinge_range)
    _add_play(coxa, f"{leg}_coxa", [0, 1, 0], backlash_rad)
    coxa.add_geom(type=_CAPSULE, fromto=[0, 0, 0, 0, 0, _g6(-l01 * 0.6)], size=[0.012, 0, 0],
                  mass=geo.MASS_BRACKET_FR05_KG, **_VISUAL)
    coxa.add_geom(type=_BOX, pos=[0, 0, _g6(-l01)], size=servo_box, mass=hw.JOINT_SERVO["femur"].mass_kg, **_VISUAL)

    femur = coxa.add_body(name=f"{leg}_femur", pos=[0, 0, _g6(-l01)])
    femur.add_joint(name=f"{leg}_femur", type=_HINGE, damping=_servo_damping(f"{leg}_femur"), axis=[-1, 0, 0],
                    range=hinge_range)
    _add_play(femur, f"{leg}_femur", [-1, 0, 0], backlash_rad)
    femur.add_geom(type=_CAPSULE, fromto=[0, 0, 0, 0, 0, _g6(-lf)], size=[0.015, 0, 0], mass=_g6(femur_mass),
                   **_VISUAL)
    femur_ext = femur.add_body(name=f"{leg}_femur_ext")
    femur_ext.add_joint(name=f"{leg}_femur_ext", type=_SLIDE, axis=[0, 0, -1],
                        range=_g12(*(e * MM for e in hw.FEMUR_EXTENSION_MM)), armature=EXTENSION_ARMATURE,
                        damping=[EXTENSION_DAMPING, 0, 0])
    femur_ext.add_geom(type=_CAPSULE, fromto=[0, 0, _g6(-lf * 0.7), 0, 0, _g6(-lf)], size=[0.011, 0, 0],
                       mass=geo.MASS_FEMUR_EXTENDER_KG[1], **_VISUAL)
    femur_ext.add_geom(type=_BOX, pos=[0, 0, _g6(-lf)], size=servo_box, mass=hw.JOINT_SERVO["tibia"].mass_kg,
                       **_VISUAL)

    tibia = femur_ext.add_body(name=f"{leg}_tibia", pos=[0, 0, _g6(-lf)])
    tibia.add_joint(name=f"{leg}_tibia", type=_HINGE, damping=_servo_damping(f"{leg}_tibia"), axis=[-1, 0, 0],
                    range=hinge_range)
    _add_play(tibia, f"{leg}_tibia", [-1, 0, 0], backlash_rad)
    tibia.add_geom(type=_CAPSULE, fromto=[0, 0, 0, 0, 0, _g6(-lt * 0.8)], size=[0.015, 0, 0], mass=_g6(tibia_mass),
                   **_VISUAL)
    tibia_ext = tibia.add_body(name=f"{leg}_tibia_ext")
    tibia_ext.add_joint(name=f"{leg}_tibia_ext", type=_SLIDE, axis=[0, 0, -1],
                        range=_g12(*(e * MM for e in hw.TIBIA_EXTENSION_MM)), armature=EXTENSION_ARMATURE,
                        damping=[EXTENSION_DAMPING, 0, 0])
    tibia_ext.add_geom(type=_CAPSULE, fromto=[0, 0, _g6(-lt * 0.6), 0, 0, _g6(-lt + r)], size=[0.011, 0, 0],
                       mass=_g6(geo.MASS_TIBIA_EXTENDER_KG[1] + geo.MASS_FOOT_KG - 0.018), **_VISUAL)
    # The foot touches the ground only through the surface's contact pairs (model._add_floor).
    tibia_ext.add_geom(name=f"{leg}_foot", type=_SPHERE, pos=[0, 0, _g6(-lt)], size=[_g6(r), 0, 0], mass=0.018,
                       contype=2, conaffinity=0, condim=3)
    tibia_ext.add_site(name=f"{leg}_foot", pos=[0, 0, _g6(-lt)], size=[0.005, 0.005, 0.005])


def _add_actuators(s: mujoco.MjSpec) -> None:
    """Position servos on the hinges (proportional, forces limited at each joint's servo stall
    torque), then the extension actuators (their ctrlrange = the actuators' travel)."""
    hinge_range = _g12(-geo.JOINT_LIMIT_RAD, geo.JOINT_LIMIT_RAD)
    for name, torque in zip(geo.JOINT_NAMES, hw.STALL_TORQUE_NM):
        a = s.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=SERVO_KP_NM_PER_RAD, kv=0.0)
        a.ctrlrange = hinge_range
        a.forcerange = [-torque, torque]
    for name in geo.ACTUATOR_NAMES:
        a = s.add_actuator(name=f"{name}_ext", target=f"{name}_ext", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=EXTENSION_KP_N_PER_M, dampratio=1)
        a.ctrlrange = _g12(*(e * MM for e in hw.EXTENSION_MM[name.split("_")[1]]))
        a.forcerange = _g12(-EXTENSION_FORCE_N, EXTENSION_FORCE_N)


def back_emf_damping(index: int) -> float:
    """Joint damping (N m s/rad) of servo `index` that gives its torque-speed envelope: with the
    drive saturated at stall torque, torque = stall x (1 - speed / no-load speed) (common.hardware)."""
    servo = hw.servo_at(index)
    return servo.stall_torque_nm / servo.no_load_speed_rad_s


def _add_floor(s: mujoco.MjSpec, surface: Surface) -> None:
    """The floor plane and (textured surfaces) the height field of knots; the feet touch them only
    through explicit contact pairs with the surface's contact (the chassis through ordinary contacts)."""
    s.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[6, 6, 0.1], material="floor",
                         contype=1, conaffinity=1, condim=3, priority=1)
    ground = [("floor", False)]
    if surface.textured:
        xs, ys = surface.grid()
        rx, ry = (xs[-1] - xs[0]) / 2, (ys[-1] - ys[0]) / 2
        top = surface.knot_height_max + surface.texture_depth
        s.add_hfield(name="texture", nrow=len(ys), ncol=len(xs), size=[rx, ry, top, 0.01],
                     userdata=list(texture_elevation(surface, 0).ravel()))
        s.worldbody.add_geom(name="texture", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="texture",
                             pos=[(xs[0] + xs[-1]) / 2, (ys[0] + ys[-1]) / 2, -surface.texture_depth],
                             rgba=[0.45, 0.4, 0.3, 1], contype=1, conaffinity=1, condim=3, priority=1)
        ground.append(("texture", True))
    for leg in geo.LEGS:
        for geom, texture in ground:
            k, b = (surface.texture_stiffness, surface.texture_damping) if texture else (
                surface.contact_stiffness, surface.contact_damping)
            d = surface.contact_impedance
            s.add_pair(name=f"{leg}_{geom}", geomname1=f"{leg}_foot", geomname2=geom, condim=3,
                       friction=list(surface.pair_friction(texture)),
                       solref=[-k, -b], solimp=[d, d, 0.001, 0.5, 2.0],
                       solreffriction=[surface.friction_timeconst, 1.0])


def texture_elevation(surface: Surface, seed: int) -> np.ndarray:
    """The height field's data for an evaluation's seed, normalised to [0, 1] as MuJoCo stores it."""
    top = surface.knot_height_max + surface.texture_depth
    return np.clip((surface.heights(seed) + surface.texture_depth) / top, 0.0, 1.0).astype(np.float32)


def spec(surface: Surface, backlash_deg: float = 0.0,
         lay_floor: Callable[[mujoco.MjSpec, Surface], None] | None = None) -> mujoco.MjSpec:
    """DyRET on this surface as a mujoco.MjSpec, built from common.hardware (via common.geometry),
    with backlash_deg of play at every servo (0 = none). lay_floor(spec, surface) lays another floor
    than the surface's own (a course of segments: sim_agent.course)."""
    backlash_rad = math.radians(check_backlash(backlash_deg))
    s = mujoco.MjSpec()
    s.modelname = "dyret"
    s.compiler.degree = False
    s.compiler.autolimits = True
    s.option.timestep = TIMESTEP_S
    s.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    s.option.impratio = 10
    s.default.joint.armature = SERVO_ARMATURE
    s.default.geom.rgba = [0.3, 0.35, 0.45, 1]
    s.visual.global_.offwidth, s.visual.global_.offheight = 1280, 720
    s.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                  rgb1=[0.55, 0.55, 0.5], rgb2=[0.45, 0.45, 0.4], width=256, height=256)
    floor = s.add_material(name="floor", texrepeat=[12, 12])
    floor.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    s.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    (lay_floor or _add_floor)(s, surface)
    if lay_floor is None and surface.pile_drag > 0:  # another floor brings its own
        pile_drag.add(s, [f"{leg}_foot" for leg in geo.LEGS], surface.pile_drag, surface.pile_depth,
                      geo.FOOT_RADIUS_MM * MM)

    trunk = s.worldbody.add_body(name="trunk", pos=[0, 0, 0.5])
    trunk.add_freejoint(name="trunk")
    trunk.add_geom(name="chassis", type=_BOX, size=_g12(*(v * MM / 2 for v in geo.CHASSIS_SIZE_MM)),
                   mass=geo.MASS_BODY_KG, contype=2, conaffinity=1)
    for leg in geo.LEGS:  # the coxa servos sit on the chassis
        trunk.add_geom(type=_BOX, pos=_g12(*(geo.HIP_POSITIONS_MM[leg] * MM)), size=[0.02, 0.025, 0.018],
                       mass=hw.JOINT_SERVO["coxa"].mass_kg, **_VISUAL)
    trunk.add_site(name="imu", pos=[0, 0, 0], size=[0.01, 0.005, 0.005])
    for leg in geo.LEGS:
        _add_leg(trunk, leg, backlash_rad)
    _add_actuators(s)
    imu = dict(objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")
    s.add_sensor(name="acc", type=mujoco.mjtSensor.mjSENS_ACCELEROMETER, **imu)
    s.add_sensor(name="gyro", type=mujoco.mjtSensor.mjSENS_GYRO, **imu)
    s.add_sensor(name="quat", type=mujoco.mjtSensor.mjSENS_FRAMEQUAT, **imu)
    s.add_sensor(name="pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, **imu)
    for name in geo.JOINT_NAMES:
        s.add_sensor(name=f"{name}_drive", type=mujoco.mjtSensor.mjSENS_ACTUATORFRC, objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
                     objname=name)
    for name in geo.JOINT_NAMES:
        s.add_sensor(name=f"{name}_vel", type=mujoco.mjtSensor.mjSENS_JOINTVEL, objtype=mujoco.mjtObj.mjOBJ_JOINT,
                     objname=name)
    return s


def mjcf(surface: Surface, backlash_deg: float = 0.0) -> str:
    """The MJCF text of DyRET on this surface (MjSpec.to_xml, for reading and other tools; it
    prints fewer digits, so compile spec(surface) rather than this text for the model of record)."""
    return spec(surface, backlash_deg).to_xml()


@dataclass(frozen=True)
class SimModel:
    """A compiled model and the addresses the runner needs (all numpy index arrays)."""

    surface: Surface
    model: mujoco.MjModel
    servo_qpos: np.ndarray  # (12,) qpos addresses of the hinges, JOINT_NAMES order
    servo_dof: np.ndarray  # (12,) dof addresses of the hinges
    ext_qpos: np.ndarray  # (8,) qpos addresses of the slides, ACTUATOR_NAMES order
    foot_sites: np.ndarray  # (4,) site ids, LEGS order
    foot_geoms: np.ndarray  # (4,) geom ids
    floor_geom: int
    trunk_body: int
    foot_bodies: np.ndarray  # (4,) body ids carrying the feet (tibia extensions)
    texture_geom: int  # the height field's geom, -1 on a flat surface
    texture_hfield: int  # its hfield id, -1 on a flat surface
    backlash_deg: float = 0.0  # play per servo joint (model docstring)
    play_qpos: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # (12,) with backlash

    def link_angles(self, data: mujoco.MjData) -> np.ndarray:
        """The links' angles (12 rad, JOINT_NAMES order): the servo hinges plus their play, if any."""
        q = data.qpos[self.servo_qpos]
        if len(self.play_qpos):
            q += data.qpos[self.play_qpos]
        return q


def _compile(surface: Surface, backlash_deg: float = 0.0, s: mujoco.MjSpec | None = None) -> SimModel:
    """The SimModel of spec(surface, backlash_deg), or of the spec s given (built with it)."""
    m = (s if s is not None else spec(surface, backlash_deg)).compile()
    jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
    servo = np.array([jid(n) for n in geo.JOINT_NAMES])
    ext = np.array([jid(f"{n}_ext") for n in geo.ACTUATOR_NAMES])
    assert m.nu == N_SERVOS + N_EXTENSIONS and m.nsensordata == N_SENSORS
    return SimModel(
        surface=surface,
        model=m,
        servo_qpos=m.jnt_qposadr[servo].copy(),
        servo_dof=m.jnt_dofadr[servo].copy(),
        ext_qpos=m.jnt_qposadr[ext].copy(),
        foot_sites=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot") for leg in geo.LEGS]),
        foot_geoms=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in geo.LEGS]),
        floor_geom=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor"),
        trunk_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk"),
        foot_bodies=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_tibia_ext") for leg in geo.LEGS]),
        texture_geom=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "texture"),
        texture_hfield=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_HFIELD, "texture"),
        backlash_deg=float(backlash_deg),
        play_qpos=m.jnt_qposadr[[jid(f"{n}_play") for n in geo.JOINT_NAMES]].copy() if backlash_deg else
        np.zeros(0, dtype=int),
    )


def build(surface: Surface, backlash_deg: float = 0.0) -> SimModel:
    """The compiled model for a surface (with backlash_deg of play per servo joint), cached
    (compiling a textured floor takes ~0.1 s). The MjModel is shared: treat it as read-only and
    give each evaluation its own MjData."""
    return _cached(surface, check_backlash(backlash_deg))


@lru_cache(maxsize=16)
def _cached(surface: Surface, backlash_deg: float) -> SimModel:
    return _compile(surface, backlash_deg)


def with_backlash(sim: SimModel, backlash_deg: float) -> SimModel:
    """sim itself if it has this backlash, else the same surface's model with it (cached)."""
    return sim if sim.backlash_deg == backlash_deg else build(sim.surface, backlash_deg)
