"""The wrist camera: a 160 x 90 RGB ray caster over the scene's primitives, in JAX.

One ray per pixel from the wrist camera (pinhole, MuJoCo camera frame: looking down -z, x
right, y up) is intersected analytically with every drawn geom: planes, boxes, ellipsoids,
cylinders (elliptic, so a squeezed can or ball visibly flattens), capsules. The nearest hit is
shaded with an ambient + Lambert + Blinn-Phong model from one key light and a procedural
per-material texture in the geom's own frame (plain, stripes, speckle, a printed band, a liquid
fill line, a printed checker). Hits are the same as MuJoCo's `mj_ray` for the primitives both
support (tested); MJX's `mjx.ray` lacks cylinders, hence this caster.

The object's main visual part is drawn deformed by the jaws' compression: narrower along the
pinch axis by the compression, bulging a little across it, so vision sees a squeeze.

`render` takes a state's kinematics (geom and camera poses) and per-geom materials; vmap it over
frames and trials. Everything is static-shaped and jit/vmap-able.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from vitacphys_jax.sim import objects as objects_lib
from vitacphys_jax.sim import world

HEIGHT, WIDTH = 90, 160
T_MAX = 10.0  # metres: "no hit"
LIGHT_DIR = np.array([-0.35, -0.45, 0.82]) / np.linalg.norm(
    [-0.35, -0.45, 0.82]
)  # towards the light
AMBIENT = 0.32
BULGE = 0.35  # sideways growth per unit of pinch compression (volume is roughly kept)

_T = mujoco.mjtGeom
PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = (
    int(_T.mjGEOM_PLANE),
    int(_T.mjGEOM_SPHERE),
    int(_T.mjGEOM_CAPSULE),
    int(_T.mjGEOM_ELLIPSOID),
    int(_T.mjGEOM_CYLINDER),
    int(_T.mjGEOM_BOX),
)
TEXTURE_CODE = {name: i for i, name in enumerate(objects_lib.TEXTURES)}


@struct.dataclass
class Materials:
    """Per drawn geom `(G, ...)`: base and second colour, texture code and parameter, gloss."""

    rgba: jax.Array  # (G, 4)
    rgba2: jax.Array  # (G, 4)
    texture: jax.Array  # (G,) int32
    tex_param: jax.Array  # (G,)
    gloss: jax.Array  # (G,)


@dataclasses.dataclass(frozen=True)
class SceneLayout:
    """Static facts about the drawn geoms of one embodiment's world (`index.visual_geoms` order)."""

    geoms: tuple[int, ...]  # model geom ids
    types: tuple[int, ...]  # mjtGeom codes
    main_slots: tuple[int, ...]  # positions (into `geoms`) of the object's main visual slots
    fovy: float
    jaw_qpos: tuple[int, int]

    def __hash__(self):
        return hash((self.geoms, self.types, self.main_slots, self.fovy, self.jaw_qpos))


def layout(embodiment: str) -> SceneLayout:
    m = world.mj_model(embodiment)
    ix = world.index(embodiment)
    geoms = ix.visual_geoms
    mains = tuple(geoms.index(ix.slot_geoms[s]) for s in world.MAIN_SLOTS)
    return SceneLayout(
        geoms=geoms,
        types=tuple(int(m.geom_type[g]) for g in geoms),
        main_slots=mains,
        fovy=float(m.cam_fovy[ix.camera]),
        jaw_qpos=ix.jaw_qpos,
    )


def materials(embodiment: str, specs) -> Materials:
    """Materials of every drawn geom for each object, `(N, G, ...)` leaves."""
    m = world.mj_model(embodiment)
    ix = world.index(embodiment)
    geoms = ix.visual_geoms
    base_rgba = np.array([m.geom_rgba[g] for g in geoms], dtype=np.float32)
    G = len(geoms)
    table_pos = geoms.index(ix.table_geom)
    out = {k: [] for k in ("rgba", "rgba2", "texture", "tex_param", "gloss")}
    for spec in specs:
        rgba, rgba2 = base_rgba.copy(), base_rgba.copy() * 0.8
        texture = np.zeros(G, np.int32)
        tex_param, gloss = np.zeros(G, np.float32), np.full(G, 0.05, np.float32)
        texture[table_pos], tex_param[table_pos] = TEXTURE_CODE["stripes"], 60.0
        rgba2[table_pos] = base_rgba[table_pos] * 0.86
        for slot in world.VISUAL_SLOTS:
            rgba[geoms.index(ix.slot_geoms[slot])] = 0.0  # hidden unless a part uses it
        for part in spec.parts:
            k = geoms.index(ix.slot_geoms[part.slot])
            rgba[k], rgba2[k] = part.rgba, part.rgba2
            texture[k], tex_param[k], gloss[k] = (
                TEXTURE_CODE[part.texture],
                part.tex_param,
                part.gloss,
            )
        for key, val in zip(out, (rgba, rgba2, texture, tex_param, gloss)):
            out[key].append(val)
    return Materials(**{k: jnp.asarray(np.stack(v)) for k, v in out.items()})


def pixel_rays(fovy_deg: float) -> np.ndarray:
    """Unit ray directions in the camera frame, `(H * W, 3)`, row-major from the top-left."""
    f = (HEIGHT / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    jj, ii = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    d = np.stack([(jj - WIDTH / 2) / f, -(ii - HEIGHT / 2) / f, -np.ones_like(jj)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d.reshape(-1, 3)


# ------------------------------------------------------------------------------------ intersection
# Each takes local ray origins o = (ox, oy, oz), each (G, 1) (one per geom), directions
# d = (dx, dy, dz), each (G, P), and extents (G, 3); returns hit distances (G, P), T_MAX when
# missed. Components are kept apart: reductions over a trailing axis of 3 vectorise poorly on a
# CPU. Rays start outside every geom (the camera is outside).


def _hit_plane(o, d, size):
    (ox, oy, oz), (dx, dy, dz) = o, d
    t = -oz / jnp.where(jnp.abs(dz) > 1e-9, dz, 1e-9)
    inside = (jnp.abs(ox + t * dx) <= size[:, 0:1]) & (jnp.abs(oy + t * dy) <= size[:, 1:2])
    return jnp.where((t > 0) & inside & (oz > 0), t, T_MAX)


def _hit_box(o, d, size):
    t_near, t_far = -T_MAX, T_MAX
    for i in range(3):
        inv = 1.0 / jnp.where(jnp.abs(d[i]) > 1e-9, d[i], 1e-9)
        t1 = (-size[:, i : i + 1] - o[i]) * inv
        t2 = (size[:, i : i + 1] - o[i]) * inv
        t_near = jnp.maximum(t_near, jnp.minimum(t1, t2))
        t_far = jnp.minimum(t_far, jnp.maximum(t1, t2))
    return jnp.where((t_near <= t_far) & (t_near > 0), t_near, T_MAX)


def _hit_ellipsoid(o, d, size):
    os_ = [o[i] / size[:, i : i + 1] for i in range(3)]
    ds = [d[i] / size[:, i : i + 1] for i in range(3)]
    a = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
    b = os_[0] * ds[0] + os_[1] * ds[1] + os_[2] * ds[2]
    c = os_[0] * os_[0] + os_[1] * os_[1] + os_[2] * os_[2] - 1.0
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / a
    return jnp.where((disc >= 0) & (t > 0), t, T_MAX)


def _hit_cylinder(o, d, size):
    """Elliptic cylinder: semi-axes size[0], size[1] across, half-height size[2]."""
    rx, ry, h = size[:, 0:1], size[:, 1:2], size[:, 2:3]
    ox, oy, oz = o[0] / rx, o[1] / ry, o[2]
    dx, dy, dz = d[0] / rx, d[1] / ry, d[2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - 1.0
    disc = b * b - a * c
    t_side = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, 1e-12)
    side_ok = (disc >= 0) & (t_side > 0) & (jnp.abs(oz + t_side * dz) <= h)
    t_cap = (jnp.sign(oz) * h - oz) / jnp.where(jnp.abs(dz) > 1e-9, dz, 1e-9)
    px, py = ox + t_cap * dx, oy + t_cap * dy
    cap_ok = (t_cap > 0) & (px * px + py * py <= 1.0) & (jnp.abs(oz) > h)
    return jnp.minimum(jnp.where(side_ok, t_side, T_MAX), jnp.where(cap_ok, t_cap, T_MAX))


def _hit_capsule(o, d, size):
    r, half = size[:, 0:1], size[:, 1:2]
    (ox, oy, oz), (dx, dy, dz) = o, d
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    t_side = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, 1e-12)
    z_side = oz + t_side * dz
    side_ok = (disc >= 0) & (t_side > 0) & (jnp.abs(z_side) <= half)
    # Otherwise the first hit, if any, is on the end sphere on the side the ray reaches first.
    cz = oz - jnp.where(jnp.where(disc >= 0, z_side, oz) > 0, half, -half)
    bb = ox * dx + oy * dy + cz * dz
    cc = ox * ox + oy * oy + cz * cz - r * r
    dd = bb * bb - cc
    ts = -bb - jnp.sqrt(jnp.maximum(dd, 0.0))
    return jnp.where(side_ok, t_side, jnp.where((dd >= 0) & (ts > 0), ts, T_MAX))


_HIT = {
    PLANE: _hit_plane,
    BOX: _hit_box,
    ELLIPSOID: _hit_ellipsoid,
    SPHERE: _hit_ellipsoid,
    CYLINDER: _hit_cylinder,
    CAPSULE: _hit_capsule,
}


def _extent(types: np.ndarray, size_G3: jax.Array) -> jax.Array:
    """MuJoCo sizes -> the three numbers each hit test reads."""
    t = jnp.asarray(types)[:, None]
    sphere = jnp.repeat(size_G3[:, :1], 3, axis=1)
    cyl = jnp.stack([size_G3[:, 0], size_G3[:, 0], size_G3[:, 1]], axis=1)
    return jnp.where(t == SPHERE, sphere, jnp.where(t == CYLINDER, cyl, size_G3))


def _normal(type_, p, ext):
    """Local outward normals at local hit points, component-wise: p and ext are 3-tuples of (P,)."""
    px, py, pz = p
    ex, ey, ez = ext
    # Box: the face whose slab the point lies on (largest |p_i| / e_i).
    ax, ay, az = jnp.abs(px) / ex, jnp.abs(py) / ey, jnp.abs(pz) / ez
    on_x = (ax >= ay) & (ax >= az)
    on_y = ~on_x & (ay >= az)
    on_z = ~on_x & ~on_y
    box = (
        jnp.where(on_x, jnp.sign(px), 0.0),
        jnp.where(on_y, jnp.sign(py), 0.0),
        jnp.where(on_z, jnp.sign(pz), 0.0),
    )
    ell = (px / (ex * ex), py / (ey * ey), pz / (ez * ez))
    cap_face = jnp.abs(pz) >= ez - 1e-5
    cyl = (
        jnp.where(cap_face, 0.0, px / (ex * ex)),
        jnp.where(cap_face, 0.0, py / (ey * ey)),
        jnp.where(cap_face, jnp.sign(pz), 0.0),
    )
    zc = jnp.clip(pz, -ey, ey)  # capsule: ext = (r, half-length, -)
    cap = (px, py, pz - zc)
    plane = (jnp.zeros_like(px), jnp.zeros_like(px), jnp.ones_like(px))
    is_box = type_ == BOX
    is_ell = (type_ == ELLIPSOID) | (type_ == SPHERE)
    is_cyl = type_ == CYLINDER
    is_cap = type_ == CAPSULE
    n = [
        jnp.where(is_box, b, jnp.where(is_ell, e, jnp.where(is_cyl, c, jnp.where(is_cap, k, q))))
        for b, e, c, k, q in zip(box, ell, cyl, cap, plane)
    ]
    norm = jnp.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) + 1e-12
    return tuple(v / norm for v in n)


def _fract_hash(x, y, z):
    return jnp.abs(jnp.sin(x * 127.1 + y * 311.7 + z * 74.7) * 43758.5453) % 1.0


def _albedo(code, param, rgb, rgb2, p, ext):
    """Texture colour at local points p; rgb, rgb2 and the result are 3-tuples of (P,) channels."""
    px, py, pz = p
    zn = pz / jnp.maximum(ext[2], 1e-6)  # -1..1 over the height
    yn = py / jnp.maximum(ext[1], 1e-6)
    stripe_on = jnp.sin(jnp.pi * param * 0.5 * (zn + 1.0)) > 0.0
    noise = _fract_hash(jnp.floor(px * 1500.0), jnp.floor(py * 1500.0), jnp.floor(pz * 1500.0))
    speck = (0.85 + 0.3 * noise) * jnp.where(noise > 0.92, 0.7, 1.0)
    in_band = jnp.abs(zn) < param
    below_fill = 0.5 * (zn + 1.0) < param
    cells = jnp.floor(param * 0.5 * (yn + 1.0)) + jnp.floor(param * 0.5 * (zn + 1.0))
    even = cells % 2 == 0
    out = []
    for c1, c2 in zip(rgb, rgb2):
        stripes = jnp.where(stripe_on, c1, 0.82 * c1 + 0.18 * c2)
        band = jnp.where(in_band, c2, c1)
        fill = jnp.where(below_fill, c2, c1)
        checker = jnp.where(even, c1, 0.6 * c1 + 0.4 * c2)
        value = jnp.where(
            code == 1,
            stripes,
            jnp.where(
                code == 2,
                c1 * speck,
                jnp.where(
                    code == 3, band, jnp.where(code == 4, fill, jnp.where(code == 5, checker, c1))
                ),
            ),
        )
        out.append(value)
    return tuple(out)


def deform_sizes(
    layout_: SceneLayout, size_G3: jax.Array, pos_offset_G3: jax.Array, jaw_q2: jax.Array
):
    """Shrink the object's main part along x by the jaws' compression, widen it across, and
    shift it towards the less compressed side. Returns (sizes, local x offsets)."""
    comp = jnp.maximum(jaw_q2[0] + jaw_q2[1], 0.0)
    shift = 0.5 * (jaw_q2[0] - jaw_q2[1])
    for k in layout_.main_slots:
        s = size_G3[k]
        t = layout_.types[k]
        if t == BOX or t == ELLIPSOID:
            new = jnp.array(
                [s[0] - 0.5 * comp, s[1] + 0.5 * BULGE * comp, s[2] + 0.25 * BULGE * comp]
            )
        else:  # cylinder: (rx, ry, h) after _extent
            new = jnp.array([s[0] - 0.5 * comp, s[1] + 0.5 * BULGE * comp, s[2]])
        size_G3 = size_G3.at[k].set(jnp.maximum(new, 0.5 * world.HIDDEN_SIZE))
        pos_offset_G3 = pos_offset_G3.at[k, 0].set(shift)
    return size_G3, pos_offset_G3


def cast(
    layout_: SceneLayout,
    geom_xpos_G3: jax.Array,
    geom_xmat_G33: jax.Array,
    ext_G3: jax.Array,
    offset_G3: jax.Array,
    visible_G: jax.Array,
    cam_pos_3: jax.Array,
    rays_P3: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Nearest hit of each ray: (distance `(P,)` (T_MAX if none), position in `layout_.geoms`
    `(P,)`, local ray origins `(G, 3)`). Extents as `_extent` returns them."""
    types = np.asarray(layout_.types)
    # Local frames: o = R^T (c - p) - offset, d = R^T ray. The directions are written as
    # broadcast multiply-adds so XLA fuses them into each hit test instead of materialising a
    # (G, P, 3) array per frame (the caster is memory-bound on a CPU).
    o_G3 = jnp.einsum("gji,gj->gi", geom_xmat_G33, cam_pos_3[None, :] - geom_xpos_G3) - offset_G3
    order, t_parts = [], []
    for code, fn in _HIT.items():
        (sel,) = np.nonzero(types == code)
        if not sel.size:
            continue
        R_S33 = geom_xmat_G33[sel]
        d_S = tuple(
            sum(R_S33[:, j, i][:, None] * rays_P3[None, :, j] for j in range(3)) for i in range(3)
        )
        o_S = tuple(o_G3[sel][:, i : i + 1] for i in range(3))
        t_SP = fn(o_S, d_S, ext_G3[sel])
        t_parts.append(jnp.where(visible_G[sel][:, None], t_SP, T_MAX))
        order.extend(sel.tolist())
    t_GP = jnp.concatenate(t_parts, axis=0)
    # Running minimum over geoms as a loop: a variadic argmin is slow on XLA's CPU backend, and
    # the loop boundary materialises the nearest hit once (left inline, XLA fuses the whole hit
    # chain into every shading consumer and recomputes it there).
    ids_G = jnp.asarray(np.array(order, np.int32))

    def nearer(carry, row):
        t_best, hit_best = carry
        t_row, g = row
        closer = t_row < t_best
        return (jnp.where(closer, t_row, t_best), jnp.where(closer, g, hit_best)), None

    n_pix = rays_P3.shape[0]
    init = (jnp.full((n_pix,), T_MAX), jnp.zeros((n_pix,), jnp.int32))
    (t_P, hit_P), _ = jax.lax.scan(nearer, init, (t_GP, ids_G))
    return t_P, hit_P, o_G3


def render(
    layout_: SceneLayout,
    geom_xpos_G3: jax.Array,
    geom_xmat_G33: jax.Array,
    geom_size_G3: jax.Array,
    cam_pos_3: jax.Array,
    cam_mat_33: jax.Array,
    jaw_q2: jax.Array,
    mats: Materials,
) -> jax.Array:
    """One RGB frame `(90, 160, 3)` uint8.

    Args (drawn geoms only, in `layout_.geoms` order): world positions `(G, 3)` and rotation
      matrices `(G, 3, 3)`, MuJoCo sizes `(G, 3)`; camera position `(3,)` and rotation `(3, 3)`;
      jaw positions `(2,)`; materials with `(G, ...)` leaves.
    """
    types = np.asarray(layout_.types)
    ext_G3 = _extent(types, geom_size_G3)
    ext_G3, offset_G3 = deform_sizes(layout_, ext_G3, jnp.zeros_like(ext_G3), jaw_q2)
    rays_P3 = jnp.asarray(pixel_rays(layout_.fovy)) @ cam_mat_33.T  # world directions
    visible_G = mats.rgba[:, 3] > 0
    t_P, hit_P, o_G3 = cast(
        layout_, geom_xpos_G3, geom_xmat_G33, ext_G3, offset_G3, visible_G, cam_pos_3, rays_P3
    )
    # Everything shading needs about the nearest geom -- frame, origin, extent, type, material --
    # picked by a one-hot product (K, G) x (G, P): one dense dot instead of per-pixel gathers,
    # which are slow on a CPU. Rows come out as contiguous (P,) channels.
    table_KG = jnp.concatenate(
        [
            geom_xmat_G33.reshape(-1, 9),
            o_G3,
            ext_G3,
            jnp.asarray(types, jnp.float32)[:, None],
            mats.rgba[:, :3],
            mats.rgba2[:, :3],
            mats.texture.astype(jnp.float32)[:, None],
            mats.tex_param[:, None],
            mats.gloss[:, None],
        ],
        axis=1,
    ).T
    onehot_GP = (jnp.arange(len(types))[:, None] == hit_P[None, :]).astype(jnp.float32)
    win_KP = jnp.dot(table_KG, onehot_GP, precision=jax.lax.Precision.HIGHEST)
    win = [win_KP[k] for k in range(win_KP.shape[0])]

    # Shade the nearest hit, component-wise.
    R = [[win[3 * i + j] for j in range(3)] for i in range(3)]  # R[i][j]: (P,)
    o_loc, ext = win[9:12], tuple(win[12:15])
    type_P = jnp.round(win[15]).astype(jnp.int32)
    rgb, rgb2 = tuple(win[16:19]), tuple(win[19:22])
    tex_P = jnp.round(win[22]).astype(jnp.int32)
    tex_param_P, gloss_P = win[23], win[24]
    ray = [rays_P3[:, j] for j in range(3)]
    d_loc = [sum(R[j][i] * ray[j] for j in range(3)) for i in range(3)]
    p_loc = tuple(o_loc[i] + t_P * d_loc[i] for i in range(3))
    n_loc = _normal(type_P, p_loc, ext)
    n = [sum(R[i][j] * n_loc[j] for j in range(3)) for i in range(3)]
    facing = n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2]
    n = [jnp.where(facing > 0, -v, v) for v in n]
    albedo = _albedo(tex_P, tex_param_P, rgb, rgb2, p_loc, ext)
    lx, ly, lz = (float(v) for v in LIGHT_DIR)
    diffuse = jnp.maximum(n[0] * lx + n[1] * ly + n[2] * lz, 0.0)
    hx, hy, hz = lx - ray[0], ly - ray[1], lz - ray[2]
    hn = jnp.sqrt(hx * hx + hy * hy + hz * hz) + 1e-12
    cos_h = jnp.maximum((n[0] * hx + n[1] * hy + n[2] * hz) / hn, 0.0)
    cos_h = cos_h * cos_h  # cos^40 by squaring: pow is costly per pixel
    cos_h = cos_h * cos_h
    cos_h = cos_h * cos_h
    spec = gloss_P * (cos_h * cos_h * cos_h * cos_h * cos_h)
    light = AMBIENT + (1 - AMBIENT) * diffuse
    # Background: a pale wall, a little darker towards the top of the image. Channels stay
    # separate (P,) arrays to the end: (P, 3) layouts vectorise poorly on a CPU.
    rows = jnp.asarray(np.repeat(np.linspace(0.85, 1.0, HEIGHT)[::-1], WIDTH).astype(np.float32))
    hit = t_P < T_MAX
    channels = []
    for a, wall in zip(albedo, (0.80, 0.82, 0.86)):
        value = jnp.where(hit, jnp.clip(a * light + spec, 0.0, 1.0), wall * rows)
        channels.append(jnp.round(value * 255.0).astype(jnp.uint8))
    return jnp.stack(channels, axis=-1).reshape(HEIGHT, WIDTH, 3)


def render_qpos(layout_: SceneLayout, mx, qpos: jax.Array, mats: Materials) -> jax.Array:
    """Frame `(90, 160, 3)` uint8 of the state with joint positions `qpos` `(nq,)` in model `mx`."""
    from mujoco import mjx  # local: keeps this module importable for pure shading tests

    d = mjx.make_data(mx).replace(qpos=qpos)
    d = mjx.camlight(mx, mjx.kinematics(mx, d))
    g = jnp.asarray(layout_.geoms)
    ix_cam = 0
    return render(
        layout_,
        d.geom_xpos[g],
        d.geom_xmat[g],
        mx.geom_size[g],
        d.cam_xpos[ix_cam],
        d.cam_xmat[ix_cam],
        qpos[jnp.asarray(layout_.jaw_qpos)],
        mats,
    )
