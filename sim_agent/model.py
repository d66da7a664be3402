"""The MuJoCo model of DyRET, generated as MJCF from common/geometry (no copied numbers).

World frame = body frame at rest: x right, y forward, z up, in m (geometry is in mm, divided here).
Per leg: coxa hinge about +y (forward), femur and tibia hinges about -x (lateral), which is exactly
the FK of common/kinematics: all-zero angles = leg straight down, positive coxa moves the foot to
-x, positive femur moves it to -y. Femur and tibia extensions are slide joints along the leg
(positive = longer, m) held by stiff position actuators. Only the foot spheres and the chassis touch
the floor (legs pass through each other, as the controller never self-collides in practice).

Actuator order: the 12 joints in geometry.JOINT_NAMES order, then the 8 extensions in
geometry.ACTUATOR_NAMES order. Sensor order: accelerometer (3), gyro (3), framequat (4) at the IMU
site, then framepos (3) of the motion-capture marker (same point, the body centre).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from common import geometry as geo
from common import hardware as hw

from .surfaces import Surface

TIMESTEP_S = 0.002
MM = 1e-3

# Servo model (sim.md): position gain of the quick model that walks the mid genome like the robot,
# critically damped; torque limited at the MX stall torques. Armature = reflected rotor inertia of
# a ~200:1 gearbox, which also keeps the stiff servos stable at 2 ms.
SERVO_KP_NM_PER_RAD = 40.0
SERVO_ARMATURE = 0.01  # kg m^2
# Gearbox friction only: the servos' speed limit is applied to the goals (common.walk.rate_limit, the
# no-load speed), since joint damping of stall/no-load torque would also slow the unsaturated servo,
# which the Dynamixel's own PID compensates.
SERVO_DAMPING = 0.05  # N m s / rad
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
N_SENSORS = 13


def _f(*v: float) -> str:
    return " ".join(f"{x:.12g}" for x in v)


def _leg_xml(leg: str) -> str:
    hip = geo.HIP_POSITIONS_MM[leg] * MM
    l01 = geo.COXA_TO_FEMUR_MM * MM
    lf = geo.FEMUR_MIN_MM * MM
    lt = geo.TIBIA_MIN_MM * MM
    r = geo.FOOT_RADIUS_MM * MM
    lim = geo.JOINT_LIMIT_RAD
    # Masses (URDF): the coxa MX-64 sits on the chassis (in the trunk); the coxa link carries its
    # FR05 bracket and the femur MX-106; the femur link its FR08 bracket, the upper extension motor
    # and the inner extender; the sliding femur part the outer extender and the tibia MX-106; the
    # tibia link likewise; the sliding tibia part the outer extender and the foot.
    femur_mass = geo.MASS_BRACKET_FR08_KG + geo.MASS_EXTENSION_MOTOR_KG + geo.MASS_FEMUR_EXTENDER_KG[0]
    tibia_mass = geo.MASS_BRACKET_FR08_KG + geo.MASS_EXTENSION_MOTOR_KG + geo.MASS_TIBIA_EXTENDER_KG[0]
    vis = 'contype="0" conaffinity="0" group="1"'
    return f"""
    <body name="{leg}_coxa" pos="{_f(*hip)}">
      <joint name="{leg}_coxa" type="hinge" axis="0 1 0" range="{_f(-lim, lim)}"/>
      <geom type="capsule" fromto="0 0 0 0 0 {-l01 * 0.6:.6g}" size="0.012" mass="{geo.MASS_BRACKET_FR05_KG}" {vis}/>
      <geom type="box" pos="0 0 {-l01:.6g}" size="0.02 0.018 0.025" mass="{hw.JOINT_SERVO['femur'].mass_kg}" {vis}/>
      <body name="{leg}_femur" pos="0 0 {-l01:.6g}">
        <joint name="{leg}_femur" type="hinge" axis="-1 0 0" range="{_f(-lim, lim)}"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-lf:.6g}" size="0.015" mass="{femur_mass:.6g}" {vis}/>
        <body name="{leg}_femur_ext">
          <joint name="{leg}_femur_ext" type="slide" axis="0 0 -1" range="{_f(*(e * MM for e in hw.FEMUR_EXTENSION_MM))}"
                 armature="{EXTENSION_ARMATURE}" damping="{EXTENSION_DAMPING}"/>
          <geom type="capsule" fromto="0 0 {-lf * 0.7:.6g} 0 0 {-lf:.6g}" size="0.011" mass="{geo.MASS_FEMUR_EXTENDER_KG[1]}" {vis}/>
          <geom type="box" pos="0 0 {-lf:.6g}" size="0.02 0.018 0.025" mass="{hw.JOINT_SERVO['tibia'].mass_kg}" {vis}/>
          <body name="{leg}_tibia" pos="0 0 {-lf:.6g}">
            <joint name="{leg}_tibia" type="hinge" axis="-1 0 0" range="{_f(-lim, lim)}"/>
            <geom type="capsule" fromto="0 0 0 0 0 {-lt * 0.8:.6g}" size="0.015" mass="{tibia_mass:.6g}" {vis}/>
            <body name="{leg}_tibia_ext">
              <joint name="{leg}_tibia_ext" type="slide" axis="0 0 -1" range="{_f(*(e * MM for e in hw.TIBIA_EXTENSION_MM))}"
                     armature="{EXTENSION_ARMATURE}" damping="{EXTENSION_DAMPING}"/>
              <geom type="capsule" fromto="0 0 {-lt * 0.6:.6g} 0 0 {-lt + r:.6g}" size="0.011"
                    mass="{geo.MASS_TIBIA_EXTENDER_KG[1] + geo.MASS_FOOT_KG - 0.018:.6g}" {vis}/>
              <geom name="{leg}_foot" type="sphere" pos="0 0 {-lt:.6g}" size="{r:.6g}" mass="0.018"
                    contype="2" conaffinity="1" condim="3"/>
              <site name="{leg}_foot" pos="0 0 {-lt:.6g}" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def _actuators_xml() -> str:
    lim = geo.JOINT_LIMIT_RAD
    out = []
    for name, torque in zip(geo.JOINT_NAMES, hw.STALL_TORQUE_NM):
        out.append(
            f'<position name="{name}" joint="{name}" kp="{SERVO_KP_NM_PER_RAD}" dampratio="1" '
            f'ctrlrange="{_f(-lim, lim)}" forcerange="{_f(-torque, torque)}"/>'
        )
    for name in geo.ACTUATOR_NAMES:
        travel = hw.EXTENSION_MM[name.split("_")[1]]
        out.append(
            f'<position name="{name}_ext" joint="{name}_ext" kp="{EXTENSION_KP_N_PER_M}" dampratio="1" '
            f'ctrlrange="{_f(*(e * MM for e in travel))}" forcerange="{_f(-EXTENSION_FORCE_N, EXTENSION_FORCE_N)}"/>'
        )
    return "\n    ".join(out)


def _floor_xml(surface: Surface) -> str:
    contact = (f'priority="1" solref="{_f(*surface.solref)}" solimp="{_f(*surface.solimp)}" '
               f'contype="1" conaffinity="2" condim="3"')
    parts = [f'<geom name="floor" type="plane" size="6 6 0.1" friction="{surface.friction:.6g} 0.005 0.0001" '
             f'material="floor" {contact}/>']
    for i, (x, y, z, r, mu) in enumerate(surface.knots()):
        parts.append(f'<geom name="knot{i}" type="sphere" pos="{_f(x, y, z)}" size="{r:.6g}" '
                     f'friction="{mu:.6g} 0.005 0.0001" rgba="0.45 0.4 0.3 1" {contact}/>')
    return "\n    ".join(parts)


def mjcf(surface: Surface) -> str:
    """The MJCF text of DyRET on this surface."""
    cx, cy, cz = (s * MM / 2 for s in geo.CHASSIS_SIZE_MM)
    hips = "\n      ".join(
        f'<geom type="box" pos="{_f(*(geo.HIP_POSITIONS_MM[leg] * MM))}" size="0.02 0.025 0.018" '
        f'mass="{hw.JOINT_SERVO["coxa"].mass_kg}" contype="0" conaffinity="0" group="1"/>' for leg in geo.LEGS
    )
    legs = "".join(_leg_xml(leg) for leg in geo.LEGS)
    return f"""<mujoco model="dyret">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP_S}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <default>
    <joint armature="{SERVO_ARMATURE}" damping="{SERVO_DAMPING}"/>
    <geom rgba="0.3 0.35 0.45 1"/>
  </default>
  <visual><global offwidth="1280" offheight="720"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.55 0.5" rgb2="0.45 0.45 0.4" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="12 12"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    {_floor_xml(surface)}
    <body name="trunk" pos="0 0 0.5">
      <freejoint name="trunk"/>
      <geom name="chassis" type="box" size="{_f(cx, cy, cz)}" mass="{geo.MASS_BODY_KG}" contype="2" conaffinity="1"/>
      {hips}
      <site name="imu" pos="0 0 0" size="0.01"/>
      {legs}
    </body>
  </worldbody>
  <actuator>
    {_actuators_xml()}
  </actuator>
  <sensor>
    <accelerometer name="acc" site="imu"/>
    <gyro name="gyro" site="imu"/>
    <framequat name="quat" objtype="site" objname="imu"/>
    <framepos name="pos" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
"""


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


def _compile(surface: Surface) -> SimModel:
    m = mujoco.MjModel.from_xml_string(mjcf(surface))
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
    )


@lru_cache(maxsize=16)
def build(surface: Surface) -> SimModel:
    """The compiled model for a surface, cached (compiling a textured floor takes ~0.1 s). The
    MjModel is shared: treat it as read-only and give each evaluation its own MjData."""
    return _compile(surface)
