"""MJCF for the two embodiments: a glove-wearing human hand and a linkage-driven robot hand.

Both are top-down pinch hands on a scripted wrist (slides x, y, z and a yaw hinge, outside the
learned action space) with the same six actuated degrees of freedom, in this order:

  0 thumb_rot    rotation of the thumb's flexion plane about the vertical
  1 thumb_flex   thumb flexion (its distal joint is coupled to it)
  2 index_flex   index flexion (coupled distal joint)
  3 middle_flex  middle flexion (coupled distal joint)
  4 ring_flex    ring flexion (visual only)
  5 little_flex  little flexion (visual only)

Coupled finger joints mimic a linkage drive: the distal joint follows the proximal one through a
joint equality `q_dist = coupling * q_prox`. A coupling near -1 keeps the fingertip pad parallel
to its starting orientation (a parallel pad pinch), which is what lets one hand pinch objects from
30 mm to 100 mm wide without edge loading the pads.

Thumb, index and middle carry a box pressure pad (60 x 40 taxels over 30 x 20 mm) on the inner
side of the distal link. Only pads collide, and only with the object (see `world.py`), because
MJX evaluates every candidate geom pair at every step.

Frames: in each finger's own frame the finger points down (-z) and its pad faces +x, towards the
object; flexion about -y swings the tip towards +x. The thumb's frame is the palm frame; index
and middle frames are turned half a turn about z so that they close towards -x.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

FINGERS = ("thumb", "index", "middle")
ACTUATED_JOINTS = (
    "thumb_rot",
    "thumb_flex",
    "index_flex",
    "middle_flex",
    "ring_flex",
    "little_flex",
)
WRIST_JOINTS = ("wrist_x", "wrist_y", "wrist_z", "wrist_yaw")
N_ACTION = len(ACTUATED_JOINTS)

# Pad half-sizes in the pad frame: x thickness (normal), y width (40 taxels), z length (60 taxels).
PAD_HALF = (0.003, 0.010, 0.015)
PAD_ROWS, PAD_COLS = 60, 40
PAD_DOME_RADIUS = 0.030  # m: curvature of the sensing skin as the solver sees it
PAD_DOME_PEAK = 0.0005  # m: how far the dome's crown stands out of the drawn skin face
# Contact bits: thumb pad touches jaw A only, index and middle pads jaw B only, table the base only.
BIT_TABLE, BIT_THUMB, BIT_FINGERS = 1, 2, 4


@dataclasses.dataclass(frozen=True)
class FingerSpec:
    """One finger: base position in the palm frame, yaw of its frame, links and coupling."""

    name: str
    base: tuple[float, float, float]
    yaw: float  # radians; 0 closes towards +x, pi towards -x
    proximal: float  # link lengths, m
    distal: float
    radius: float  # link radius, m
    coupling: float  # q_distal = coupling * q_proximal
    has_pad: bool
    open_range: tuple[float, float]  # proximal joint range, rad


@dataclasses.dataclass(frozen=True)
class HandSpec:
    """An embodiment: geometry, appearance and actuator gains.

    Actuator gains are in N m/rad. Pad forces follow from gain x angle error / lever arm, so the
    thumb gain is about twice a finger's gain: the thumb opposes index and middle together.
    """

    name: str
    fingers: tuple[FingerSpec, ...]
    palm_half: tuple[float, float, float]
    palm_rgba: tuple[float, float, float, float]
    link_rgba: tuple[float, float, float, float]
    pad_rgba: tuple[float, float, float, float]
    link_shape: str  # "capsule" (glove) or "box" (machined links)
    kp_thumb_rot: float
    kp_thumb: float
    kp_finger: float
    max_torque_thumb: float  # N m, caps the pinch force
    max_torque_finger: float
    camera_pos: tuple[float, float, float]  # wrist camera in the palm frame
    camera_target: tuple[float, float, float]
    camera_fovy: float  # degrees

    def __post_init__(self):
        names = tuple(f.name for f in self.fingers)
        if names != ("thumb", "index", "middle", "ring", "little"):
            raise ValueError(f"HandSpec {self.name!r}: fingers must be thumb..little, got {names}")
        if self.link_shape not in ("capsule", "box"):
            raise ValueError(
                f"HandSpec {self.name!r}: link_shape={self.link_shape!r} not capsule|box"
            )
        for f in self.fingers:
            if not (f.proximal > 0 and f.distal > 0 and f.radius > 0):
                raise ValueError(f"HandSpec {self.name!r}: finger {f.name} needs positive lengths")
        for key in (
            "kp_thumb",
            "kp_finger",
            "kp_thumb_rot",
            "max_torque_thumb",
            "max_torque_finger",
        ):
            if getattr(self, key) <= 0:
                raise ValueError(f"HandSpec {self.name!r}: {key}={getattr(self, key)} must be > 0")
        if not 20.0 <= self.camera_fovy <= 120.0:
            raise ValueError(
                f"HandSpec {self.name!r}: camera_fovy={self.camera_fovy} not in [20, 120]"
            )


_PI = 3.141592653589793

HUMAN = HandSpec(
    name="human",
    fingers=(
        FingerSpec(
            "thumb", (-0.050, 0.0, -0.012), 0.0, 0.046, 0.038, 0.0105, -0.85, True, (-0.6, 1.2)
        ),
        FingerSpec(
            "index", (0.050, 0.012, -0.012), _PI, 0.050, 0.040, 0.0090, -0.85, True, (-0.6, 1.2)
        ),
        FingerSpec(
            "middle", (0.050, -0.012, -0.012), _PI, 0.052, 0.040, 0.0090, -0.85, True, (-0.6, 1.2)
        ),
        FingerSpec(
            "ring", (0.040, -0.034, -0.010), _PI, 0.046, 0.034, 0.0085, 0.9, False, (0.0, 1.6)
        ),
        FingerSpec(
            "little", (0.030, -0.052, -0.008), _PI, 0.038, 0.028, 0.0075, 0.9, False, (0.0, 1.6)
        ),
    ),
    palm_half=(0.050, 0.045, 0.013),
    palm_rgba=(0.22, 0.30, 0.45, 1.0),  # dark blue knit glove
    link_rgba=(0.25, 0.34, 0.50, 1.0),
    pad_rgba=(0.85, 0.85, 0.80, 1.0),  # pale sensor skin over the fingertips
    link_shape="capsule",
    kp_thumb_rot=6.0,
    kp_thumb=24.0,
    kp_finger=12.0,
    max_torque_thumb=3.6,
    max_torque_finger=1.8,
    camera_pos=(0.0, 0.105, -0.012),
    camera_target=(0.0, 0.0, -0.088),
    camera_fovy=70.0,
)

ROBOT = HandSpec(
    name="robot",
    fingers=(
        FingerSpec(
            "thumb", (-0.054, 0.0, -0.016), 0.0, 0.050, 0.034, 0.0095, -1.0, True, (-0.55, 1.1)
        ),
        FingerSpec(
            "index", (0.054, 0.013, -0.016), _PI, 0.054, 0.036, 0.0085, -1.0, True, (-0.55, 1.1)
        ),
        FingerSpec(
            "middle", (0.054, -0.013, -0.016), _PI, 0.054, 0.036, 0.0085, -1.0, True, (-0.55, 1.1)
        ),
        FingerSpec(
            "ring", (0.046, -0.036, -0.016), _PI, 0.050, 0.032, 0.0080, 1.0, False, (0.0, 1.5)
        ),
        FingerSpec(
            "little", (0.038, -0.056, -0.016), _PI, 0.044, 0.028, 0.0075, 1.0, False, (0.0, 1.5)
        ),
    ),
    palm_half=(0.056, 0.050, 0.016),
    palm_rgba=(0.12, 0.12, 0.13, 1.0),  # anodised black
    link_rgba=(0.70, 0.71, 0.74, 1.0),  # brushed aluminium
    pad_rgba=(0.85, 0.85, 0.80, 1.0),  # the same sensor skin as the glove
    link_shape="box",
    kp_thumb_rot=8.0,
    kp_thumb=26.0,
    kp_finger=13.0,
    max_torque_thumb=3.6,
    max_torque_finger=1.8,
    camera_pos=(0.0, 0.115, -0.018),
    camera_target=(0.0, 0.0, -0.094),
    camera_fovy=72.0,
)

EMBODIMENTS = {"human": HUMAN, "robot": ROBOT}


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _link_geom(spec: HandSpec, name: str, length: float, radius: float) -> str:
    """A visual link hanging down from its joint by `length`."""
    common = f'name="{name}" contype="0" conaffinity="0" group="1" rgba="{_fmt(spec.link_rgba)}"'
    if spec.link_shape == "capsule":
        half = max(length / 2 - radius * 0.5, 1e-4)
        return (
            f'<geom {common} type="capsule" size="{radius:.5g} {half:.5g}" '
            f'pos="0 0 {-length / 2:.5g}" mass="0.012"/>'
        )
    return (
        f'<geom {common} type="box" size="{radius:.5g} {radius * 0.9:.5g} {length / 2:.5g}" '
        f'pos="0 0 {-length / 2:.5g}" mass="0.012"/>'
    )


def _finger_xml(spec: HandSpec, f: FingerSpec) -> str:
    """Body tree of one finger, in the palm frame."""
    lo, hi = f.open_range
    qc_lo, qc_hi = sorted((f.coupling * lo, f.coupling * hi))
    # Light damping: the pad force at first touch is set by how far the target leads the finger,
    # and that lag is damping x speed / gain.
    joint_common = 'armature="0.002" damping="0.12"'
    yaw_q = f"{math.cos(f.yaw / 2):.6g} 0 0 {math.sin(f.yaw / 2):.6g}"
    lines = [f'<body name="{f.name}_base" pos="{_fmt(f.base)}" quat="{yaw_q}">']
    if f.name == "thumb":
        lines.append(
            '<joint name="thumb_rot" type="hinge" axis="0 0 1" range="-0.35 0.35" '
            'armature="0.002" damping="0.3"/>'
        )
    lines.append(
        f'<joint name="{f.name}_flex" type="hinge" axis="0 -1 0" range="{lo:.4g} {hi:.4g}" '
        f"{joint_common}/>"
    )
    lines.append(_link_geom(spec, f"{f.name}_proximal", f.proximal, f.radius))
    if f.has_pad:
        lines.append(f'<body name="{f.name}_distal" pos="0 0 {-f.proximal:.5g}">')
        lines.append(
            f'<joint name="{f.name}_dist" type="hinge" axis="0 -1 0" '
            f'range="{qc_lo - 0.1:.4g} {qc_hi + 0.1:.4g}" {joint_common}/>'
        )
    else:
        # Fingers without pads never touch anything: a fixed curl instead of a coupled joint
        # saves a degree of freedom and a constraint row per step.
        lines.append(
            f'<body name="{f.name}_distal" pos="0 0 {-f.proximal:.5g}" '
            f'euler="0 {-f.coupling * 0.6:.4g} 0">'
        )
    lines.append(_link_geom(spec, f"{f.name}_distal_link", f.distal, f.radius * 0.92))
    if f.has_pad:
        tx, ty, tz = PAD_HALF
        # The pad sits on the inner (+x) side of the distal link, centred 60% of the way down.
        px = f.radius * 0.92 + tx
        pz = -0.60 * f.distal
        contype = BIT_THUMB if f.name == "thumb" else BIT_FINGERS
        # The skin is drawn as a thin box; the solver sees a shallow dome (a large sphere whose
        # cap peaks PAD_DOME_PEAK beyond the skin face). One analytic contact per pad and object
        # shape (sphere-box, sphere-capsule) is robust in MJX, where flat box-box pad contacts
        # degenerate to corner points. condim 4 adds the torsional friction a fingertip's finite
        # patch has, without which a point-contact pinch lets objects spin about the pinch axis.
        lines.append(
            f'<geom name="pad_{f.name}_skin" type="box" size="{tx} {ty} {tz}" '
            f'pos="{px:.5g} 0 {pz:.5g}" '
            f'contype="0" conaffinity="0" group="1" rgba="{_fmt(spec.pad_rgba)}" mass="0.004"/>'
        )
        cx = px + tx + PAD_DOME_PEAK - PAD_DOME_RADIUS
        lines.append(
            f'<geom name="pad_{f.name}" type="sphere" size="{PAD_DOME_RADIUS}" '
            f'pos="{cx:.6g} 0 {pz:.5g}" '
            f'contype="{contype}" conaffinity="0" condim="4" friction="0.1 0.0005 0.0001" '
            f'solref="0.01 1" solimp="0.9 0.95 0.001" group="3" rgba="1 1 1 0" mass="0"/>'
        )
        lines.append(
            f'<site name="pad_{f.name}_face" pos="{px + tx + PAD_DOME_PEAK:.6g} 0 {pz:.5g}" '
            'size="0.001"/>'
        )
    lines.append("</body>")
    lines.append("</body>")
    return "\n".join(lines)


def _camera_xyaxes(pos, target) -> tuple[float, ...]:
    """MuJoCo camera axes looking from `pos` at `target` with the palm's +z up in the image."""
    p, t = np.asarray(pos, float), np.asarray(target, float)
    forward = (t - p) / np.linalg.norm(t - p)
    # Cameras look along their -z; image right is +x of the camera frame.
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return (*right, *up)


def hand_body_xml(spec: HandSpec) -> str:
    """The wrist body with palm, fingers, pads and wrist camera (goes inside <worldbody>)."""
    fingers = "\n".join(_finger_xml(spec, f) for f in spec.fingers)
    px, py, pz = spec.palm_half
    palm_type = "ellipsoid" if spec.link_shape == "capsule" else "box"
    xy = _camera_xyaxes(spec.camera_pos, spec.camera_target)
    return f"""
<body name="wrist" pos="0 0 0">
  <joint name="wrist_x" type="slide" axis="1 0 0" range="-0.4 0.4" damping="40" armature="0.05"/>
  <joint name="wrist_y" type="slide" axis="0 1 0" range="-0.4 0.4" damping="40" armature="0.05"/>
  <joint name="wrist_z" type="slide" axis="0 0 1" range="0 0.6" damping="40" armature="0.05"/>
  <joint name="wrist_yaw" type="hinge" axis="0 0 1" range="-3.5 3.5" damping="1.5" armature="0.01"/>
  <inertial pos="0 0 0.01" mass="0.35" diaginertia="6e-4 6e-4 8e-4"/>
  <geom name="palm" type="{palm_type}" size="{px} {py} {pz}" contype="0" conaffinity="0" group="1"
        rgba="{_fmt(spec.palm_rgba)}"/>
  <geom name="forearm" type="capsule" size="{0.024 if palm_type == "ellipsoid" else 0.026} 0.05"
        pos="0 -0.02 0.07" euler="0.35 0 0" contype="0" conaffinity="0" group="1"
        rgba="{_fmt(spec.palm_rgba)}"/>
  <geom name="camera_mount" type="box" size="0.008 0.012 0.006" pos="{_fmt(spec.camera_pos)}"
        contype="0" conaffinity="0" group="3" rgba="0.1 0.1 0.1 1"/>
  <camera name="wrist_cam" pos="{_fmt(spec.camera_pos)}" xyaxes="{_fmt(xy)}"
          fovy="{spec.camera_fovy}"/>
  {fingers}
</body>
"""


def hand_actuator_xml(spec: HandSpec) -> str:
    """Position actuators: the six hand joints first (the action space), then the wrist."""
    f = {fs.name: fs for fs in spec.fingers}

    def pos_act(joint, kp, kv, lo, hi, tmax):
        return (
            f'<position name="act_{joint}" joint="{joint}" kp="{kp:.5g}" kv="{kv:.5g}" '
            f'ctrlrange="{lo:.4g} {hi:.4g}" forcerange="{-tmax:.4g} {tmax:.4g}"/>'
        )

    acts = [
        pos_act("thumb_rot", spec.kp_thumb_rot, 0.15, -0.35, 0.35, 2.0),
        pos_act("thumb_flex", spec.kp_thumb, 0.25, *f["thumb"].open_range, spec.max_torque_thumb),
        pos_act("index_flex", spec.kp_finger, 0.14, *f["index"].open_range, spec.max_torque_finger),
        pos_act(
            "middle_flex", spec.kp_finger, 0.14, *f["middle"].open_range, spec.max_torque_finger
        ),
        pos_act("ring_flex", spec.kp_finger * 0.5, 0.08, *f["ring"].open_range, 1.0),
        pos_act("little_flex", spec.kp_finger * 0.5, 0.08, *f["little"].open_range, 1.0),
        '<position name="act_wrist_x" joint="wrist_x" kp="5000" kv="0" ctrlrange="-0.4 0.4"/>',
        '<position name="act_wrist_y" joint="wrist_y" kp="5000" kv="0" ctrlrange="-0.4 0.4"/>',
        '<position name="act_wrist_z" joint="wrist_z" kp="5000" kv="0" ctrlrange="0 0.6"/>',
        '<position name="act_wrist_yaw" joint="wrist_yaw" kp="60" kv="0" ctrlrange="-3.5 3.5"/>',
    ]
    return "<actuator>\n" + "\n".join(acts) + "\n</actuator>"


def hand_equality_xml(spec: HandSpec) -> str:
    """Joint couplings q_dist = coupling * q_prox (the linkage)."""
    rows = [
        f'<joint joint1="{f.name}_dist" joint2="{f.name}_flex" polycoef="0 {f.coupling:.5g} 0 0 0" '
        f'solref="0.008 1"/>'
        for f in spec.fingers
        if f.has_pad
    ]
    return "<equality>\n" + "\n".join(rows) + "\n</equality>"
