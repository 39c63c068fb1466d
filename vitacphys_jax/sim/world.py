"""Assembly of the simulated lab: table, hand and one object slot, and its batched model fields.

One MuJoCo model structure per embodiment serves every object of the catalogue. The object slot
is a free core body (its base box stands on the table) with two jaws on slide joints along the
object's local x, the pinch axis. Each jaw carries a full-size copy of the object's contact
shape as a box and as a capsule (a sphere is a capsule of zero length); the shape an object does
not use is shrunk to a speck at its centre, where no pad can reach it. The thumb pad collides
with jaw A only and the index and middle pads with jaw B only, so each jaw presents one side of
the object to one side of the hand. Jaw springs give the object its stiffness (rigid objects
get stiff springs with inertia scaled so the jaw's natural frequency stays resolvable at the
physics step); joint ranges give the compression limit.

Everything that differs between objects -- sizes, mass, inertia, centre of mass, friction, jaw
stiffness, damping, inertia and range, visual sizes, poses and colours -- lives in batched
`mjx.Model` fields, so one compiled rollout serves every object of the catalogue.

Visual geoms (group 2) are drawn by `camera.py` and never collide. The main visual body of an
object has a box, a cylinder and an ellipsoid slot (one is shown); four accessory slots add
handles, caps, necks, labels and heads.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import mujoco
import numpy as np
from mujoco import mjx

from vitacphys_jax.sim import hand as hand_lib

TIMESTEP = 1.0 / 300.0
FPS = 30.0
SUBSTEPS = 10  # physics steps per 30 Hz frame

MAIN_SLOTS = ("vis_main_box", "vis_main_cyl", "vis_main_ell")
ACC_SLOTS = ("vis_acc_box", "vis_acc_cyl_a", "vis_acc_cyl_b", "vis_acc_ell")
VISUAL_SLOTS = MAIN_SLOTS + ACC_SLOTS
SLOT_TYPES = {
    "vis_main_box": "box",
    "vis_main_cyl": "cylinder",
    "vis_main_ell": "ellipsoid",
    "vis_acc_box": "box",
    "vis_acc_cyl_a": "cylinder",
    "vis_acc_cyl_b": "cylinder",
    "vis_acc_ell": "ellipsoid",
}
HIDDEN_SIZE = 1e-4  # half-size of an unused contact shape, m
JAW_MASS = 0.002  # kg per jaw
JAW_OMEGA = 200.0  # rad/s: jaw natural frequency kept at ~6 physics steps per period
# Frictional-to-normal impedance ratio. MJX scales pyramid-edge regularisation by 1/impratio,
# so a larger value stiffens friction and removes most of the creep of soft contacts under a
# held load (the object slowly sliding out of a firm pinch).
IMPRATIO = 10.0


def _f(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _object_xml(obj) -> str:
    """The object slot: core body, base box, visual slots and two jaws, filled from `obj` (an
    `objects.ObjectSpec`) or with a template box when `obj` is None."""
    if obj is None:
        half, shape, mass = (0.025, 0.03, 0.04), "box", 0.1
        inertia, com, friction = (1e-4, 1e-4, 1e-4), (0.0, 0.0, 0.0), 0.5
        k_n_per_mm, max_comp_mm, parts = 1.0, 10.0, {}
    else:
        half, shape, mass = obj.half, obj.shape, obj.mass_kg
        inertia, com, friction = obj.inertia, obj.com, obj.friction
        k_n_per_mm, max_comp_mm = obj.stiffness_n_per_mm, obj.max_compression_mm
        parts = {p.slot: p for p in obj.parts}
    hx, hy, hz = half
    base = (0.98 * hx, 0.98 * hy, hz) if shape == "box" else (0.85 * hx, 0.85 * hy, hz)
    if shape == "box":
        jaw_box, jaw_cap = (hx, hy, hz), (HIDDEN_SIZE, HIDDEN_SIZE)
    else:
        jaw_box, jaw_cap = (HIDDEN_SIZE,) * 3, (hx, 0.8 * hz if shape == "capsule" else 1e-6)
    k = k_n_per_mm * 1000.0
    # Stiff jaws get inertia so their natural frequency stays at JAW_OMEGA (resolvable at the
    # physics step); soft ones keep a small floor. Damping ratio 0.7.
    armature = max(k / JAW_OMEGA**2, 0.001)
    damping = 2 * 0.7 * (k * (armature + JAW_MASS)) ** 0.5
    # Torsional friction of a fingertip patch: about (2/3) mu a for a disc of radius a ~ 5 mm.
    fr = f'friction="{friction:.6g} {0.0035 * friction:.6g} 0.0001"'
    vis = []
    for slot in VISUAL_SLOTS:
        t = SLOT_TYPES[slot]
        part = parts.get(slot)
        if part is None:
            size, pos, euler, rgba = (HIDDEN_SIZE,) * 3, (0, 0, 0), (0, 0, 0), (0, 0, 0, 0)
        else:
            size = tuple(part.size) + (HIDDEN_SIZE,) * (3 - len(part.size))
            pos, euler, rgba = part.pos, part.euler, part.rgba
        nsize = {"box": 3, "cylinder": 2, "ellipsoid": 3}[t]
        vis.append(
            f'<geom name="{slot}" type="{t}" size="{_f(size[:nsize])}" pos="{_f(pos)}" '
            f'euler="{_f(euler)}" contype="0" conaffinity="0" group="2" rgba="{_f(rgba)}"/>'
        )
    jaws = []
    for jaw, axis, bit in (
        ("a", "1 0 0", hand_lib.BIT_THUMB),
        ("b", "-1 0 0", hand_lib.BIT_FINGERS),
    ):
        jaws.append(
            f"""
    <body name="jaw_{jaw}" pos="0 0 0">
      <joint name="jaw_{jaw}" type="slide" axis="{axis}" range="0 {max_comp_mm / 2000.0:.9g}"
             stiffness="{k:.9g}" damping="{damping:.9g}" armature="{armature:.9g}" limited="true"
             solreflimit="0.01 1"/>
      <inertial pos="0 0 0" mass="{JAW_MASS}" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="jaw_{jaw}_box" type="box" size="{_f(jaw_box)}" contype="0" conaffinity="{bit}"
            condim="4" {fr} group="3" rgba="1 0 0 0"/>
      <geom name="jaw_{jaw}_cap" type="capsule" size="{_f(jaw_cap)}" contype="0"
            conaffinity="{bit}" condim="4" {fr} group="3" rgba="0 1 0 0"/>
    </body>"""
        )
    return f"""
    <body name="object" pos="0 0 {hz:.9g}">
      <freejoint name="object_free"/>
      <inertial pos="{_f(com)}" mass="{mass - 2 * JAW_MASS:.9g}" diaginertia="{_f(inertia)}"/>
      <geom name="obj_base" type="box" size="{_f(base)}" contype="0"
            conaffinity="{hand_lib.BIT_TABLE}" condim="3" friction="0.1 0.005 0.0001" group="3"
            rgba="0 0 1 0"/>
      {"".join(vis)}
      {"".join(jaws)}
    </body>"""


def world_xml(spec: hand_lib.HandSpec, obj=None) -> str:
    """The MJCF of the lab for one embodiment, with object `obj` (template box if None)."""
    return f"""
<mujoco model="vitacphys_lab_{spec.name}">
  <compiler angle="radian" autolimits="true" inertiafromgeom="auto"/>
  <option timestep="{TIMESTEP:.10g}" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="8" ls_iterations="8" impratio="{IMPRATIO:g}">
    <flag eulerdamp="disable"/>
  </option>
  <asset>
    <material name="plain" rgba="1 1 1 1"/>
  </asset>
  <worldbody>
    <geom name="table" type="plane" size="0.8 0.8 0.01" contype="{hand_lib.BIT_TABLE}"
          conaffinity="0" friction="0.6 0.005 0.0001" group="0" rgba="0.62 0.52 0.40 1"/>
    {hand_lib.hand_body_xml(spec)}
    {_object_xml(obj)}
  </worldbody>
  {hand_lib.hand_actuator_xml(spec)}
  {hand_lib.hand_equality_xml(spec)}
</mujoco>
"""


def object_mj_model(embodiment: str, obj) -> mujoco.MjModel:
    """The lab compiled with object `obj` in its slot: the exact C-engine model of one object."""
    return mujoco.MjModel.from_xml_string(world_xml(hand_lib.EMBODIMENTS[embodiment], obj))


@dataclasses.dataclass(frozen=True)
class WorldIndex:
    """Integer ids and addresses into the model, shared by every part of the lab."""

    pad_geoms: tuple[int, int, int]  # thumb, index, middle
    pad_sites: tuple[int, int, int]
    jaw_geoms: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]  # per pad: (box, capsule)
    jaw_qpos: tuple[int, int]  # qpos addresses of jaw A and jaw B
    jaw_dof: tuple[int, int]
    jaw_joints: tuple[int, int]
    jaw_bodies: tuple[int, int]
    object_body: int
    object_qpos: int  # free joint: 3 position + 4 quaternion
    object_dof: int
    base_geom: int
    table_geom: int
    visual_geoms: tuple[int, ...]  # every geom the camera draws (groups 0, 1 and 2)
    slot_geoms: dict  # visual slot name -> geom id
    hand_qpos: tuple[int, ...]  # the six actuated hand joints
    wrist_qpos: tuple[int, ...]
    wrist_dof: tuple[int, ...]
    camera: int
    nq: int
    nv: int
    nu: int

    def __hash__(self):  # usable as a static argument
        return id(self)


def _ids(m: mujoco.MjModel, kind, names) -> tuple[int, ...]:
    out = []
    for n in names:
        i = mujoco.mj_name2id(m, kind, n)
        if i < 0:
            raise ValueError(f"world model has no {kind.name} named {n!r}")
        out.append(i)
    return tuple(out)


def world_index(m: mujoco.MjModel) -> WorldIndex:
    """Look up every id the lab needs by name."""
    G, J, B, S = (
        mujoco.mjtObj.mjOBJ_GEOM,
        mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtObj.mjOBJ_BODY,
        mujoco.mjtObj.mjOBJ_SITE,
    )
    pads = _ids(m, G, [f"pad_{f}" for f in hand_lib.FINGERS])
    sites = _ids(m, S, [f"pad_{f}_face" for f in hand_lib.FINGERS])
    ja = _ids(m, G, ["jaw_a_box", "jaw_a_cap"])
    jb = _ids(m, G, ["jaw_b_box", "jaw_b_cap"])
    jaw_j = _ids(m, J, ["jaw_a", "jaw_b"])
    hand_j = _ids(m, J, hand_lib.ACTUATED_JOINTS)
    wrist_j = _ids(m, J, hand_lib.WRIST_JOINTS)
    obj_j = _ids(m, J, ["object_free"])[0]
    slots = dict(zip(VISUAL_SLOTS, _ids(m, G, VISUAL_SLOTS)))
    visual = tuple(int(g) for g in range(m.ngeom) if m.geom_group[g] in (0, 1, 2))
    return WorldIndex(
        pad_geoms=pads,
        pad_sites=sites,
        jaw_geoms=(ja, jb, jb),
        jaw_qpos=tuple(int(m.jnt_qposadr[j]) for j in jaw_j),
        jaw_dof=tuple(int(m.jnt_dofadr[j]) for j in jaw_j),
        jaw_joints=jaw_j,
        jaw_bodies=_ids(m, B, ["jaw_a", "jaw_b"]),
        object_body=_ids(m, B, ["object"])[0],
        object_qpos=int(m.jnt_qposadr[obj_j]),
        object_dof=int(m.jnt_dofadr[obj_j]),
        base_geom=_ids(m, G, ["obj_base"])[0],
        table_geom=_ids(m, G, ["table"])[0],
        visual_geoms=visual,
        slot_geoms=slots,
        hand_qpos=tuple(int(m.jnt_qposadr[j]) for j in hand_j),
        wrist_qpos=tuple(int(m.jnt_qposadr[j]) for j in wrist_j),
        wrist_dof=tuple(int(m.jnt_dofadr[j]) for j in wrist_j),
        camera=_ids(m, mujoco.mjtObj.mjOBJ_CAMERA, ["wrist_cam"])[0],
        nq=m.nq,
        nv=m.nv,
        nu=m.nu,
    )


@functools.cache
def mj_model(embodiment: str) -> mujoco.MjModel:
    """The compiled MuJoCo model of the lab for `embodiment` ("human" or "robot"); cached."""
    if embodiment not in hand_lib.EMBODIMENTS:
        raise ValueError(f"embodiment={embodiment!r} must be one of {sorted(hand_lib.EMBODIMENTS)}")
    return mujoco.MjModel.from_xml_string(world_xml(hand_lib.EMBODIMENTS[embodiment]))


@functools.cache
def index(embodiment: str) -> WorldIndex:
    """The `WorldIndex` of `mj_model(embodiment)`; cached."""
    return world_index(mj_model(embodiment))


@functools.cache
def mjx_model(embodiment: str) -> mjx.Model:
    """The template `mjx.Model` (unbatched) of the lab; cached."""
    return mjx.put_model(mj_model(embodiment))


# Model fields that vary per object (leading batch axis when batched).
BATCHED_FIELDS = (
    "body_pos",
    "body_mass",
    "body_subtreemass",
    "body_inertia",
    "body_ipos",
    "body_invweight0",
    "dof_invweight0",
    "geom_size",
    "geom_pos",
    "geom_quat",
    "geom_rgba",
    "geom_friction",
    "geom_rbound",
    "geom_aabb",
    "jnt_stiffness",
    "jnt_range",
    "dof_damping",
    "dof_armature",
    "dof_M0",
    "qpos0",
    "qpos_spring",
)


def batched_model(mx: mjx.Model, fields: dict[str, np.ndarray]) -> tuple[mjx.Model, mjx.Model]:
    """Replace per-object fields by `(B, ...)` arrays; returns (model, in_axes) for `jax.vmap`.

    Args:
      mx: the template model. fields: name -> `(B, *template_shape)` array, names from
        `BATCHED_FIELDS`.
    """
    unknown = set(fields) - set(BATCHED_FIELDS)
    if unknown:
        raise ValueError(f"fields {sorted(unknown)} are not batched model fields {BATCHED_FIELDS}")
    sizes = set()
    for name, arr in fields.items():
        template = np.shape(getattr(mx, name))
        if tuple(arr.shape[1:]) != tuple(template):
            raise ValueError(f"field {name}: expected (B, *{template}), got {arr.shape}")
        sizes.add(arr.shape[0])
    if len(sizes) != 1:
        raise ValueError(f"batched fields disagree on the batch size: {sorted(sizes)}")
    mx_b = mx.tree_replace({k: jax.numpy.asarray(v) for k, v in fields.items()})
    in_axes = jax.tree_util.tree_map(lambda _: None, mx)
    in_axes = in_axes.tree_replace({k: 0 for k in fields})
    return mx_b, in_axes


def object_model_fields(embodiment: str, specs) -> dict[str, np.ndarray]:
    """Per-object values of `BATCHED_FIELDS`: name -> `(N, *field_shape)` arrays, N = len(specs).

    Each object is compiled into the lab by MuJoCo itself, so inertia-derived quantities
    (constraint scaling `*_invweight0`, bounding volumes) are those of an unbatched model. The
    structure never changes between objects; this is checked.
    """
    spec = hand_lib.EMBODIMENTS[embodiment]
    per_object = [_fields_of_xml(embodiment, world_xml(spec, obj)) for obj in specs]
    return {name: np.stack([f[name] for f in per_object]) for name in BATCHED_FIELDS}


@functools.lru_cache(maxsize=256)
def _fields_of_xml(embodiment: str, xml: str) -> dict[str, np.ndarray]:
    template = mj_model(embodiment)
    m = mujoco.MjModel.from_xml_string(xml)
    if (m.nq, m.nv, m.ngeom, m.nbody) != (
        template.nq,
        template.nv,
        template.ngeom,
        template.nbody,
    ) or not (np.array_equal(m.geom_type, template.geom_type)):
        raise ValueError(f"an object changed the structure of the {embodiment} lab model")
    return {name: np.array(getattr(m, name)) for name in BATCHED_FIELDS}


@functools.cache
def pinch_table(embodiment: str) -> dict[str, np.ndarray]:
    """Pad-face kinematics against flexion angle, from MuJoCo's forward kinematics.

    With the wrist at the origin, yaw 0, thumb rotation 0 and every coupled distal joint at its
    linkage value, for flexion angles `theta` (rad) on a grid: `face_x` `(n, 3)` the x of each
    pad face (thumb negative, index and middle positive) and `centre_z` `(n, 3)` the height of
    each pad centre. The demonstrator uses it as a person's sense of their own hand.
    """
    spec = hand_lib.EMBODIMENTS[embodiment]
    m = mj_model(embodiment)
    ix = index(embodiment)
    d = mujoco.MjData(m)
    lo, hi = spec.fingers[0].open_range
    theta_n = np.linspace(lo, hi, 64)
    face_x, centre_z = [], []
    for th in theta_n:
        d.qpos[:] = m.qpos0
        for f in spec.fingers[:3]:
            d.qpos[
                m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{f.name}_flex")]
            ] = th
            d.qpos[
                m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{f.name}_dist")]
            ] = f.coupling * th
        mujoco.mj_kinematics(m, d)
        face_x.append([d.site_xpos[s][0] for s in ix.pad_sites])
        centre_z.append([d.geom_xpos[g][2] for g in ix.pad_geoms])
    return {"theta": theta_n, "face_x": np.array(face_x), "centre_z": np.array(centre_z)}
