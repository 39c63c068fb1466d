"""What an object of the lab is: its contact shape, physical parameters and visible parts.

An `ObjectSpec` is plain data. `world.object_model_fields` turns it into model fields;
`camera.py` draws its `VisualPart`s; the catalogue (`catalogue.py`) makes 72 of them.

Contact shapes are those MJX's JAX backend collides analytically against box pads: "box",
"capsule" (cylinders stand for cups, bottles and cans: their sides are a capsule's cylindrical
part) and "sphere" (a capsule of zero length). The visual main part may be a box, a cylinder or
an ellipsoid; on the pinch axis (object x) it coincides with the contact shape.
"""

from __future__ import annotations

import dataclasses
import math

CONTACT_SHAPES = ("box", "capsule", "sphere")
VISUAL_TYPES = ("box", "cylinder", "ellipsoid")
# Procedural textures drawn by the camera (index = code).
TEXTURES = ("plain", "stripes", "speckle", "band", "fill", "checker")
# Crush limit for objects that never crush (rigid): compression can not reach it.
NO_CRUSH = math.inf


@dataclasses.dataclass(frozen=True)
class VisualPart:
    """One drawn primitive in the object frame (metres, radians, RGBA in [0, 1]).

    `slot` names the visual geom slot of the world (see `world.VISUAL_SLOTS`); the main part is
    drawn deformed by the jaw compression. `texture` is a code from `TEXTURES`; `tex_param` is its
    parameter (stripe count, band height, fill level as a fraction of the height, ...).
    """

    slot: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    rgba2: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 1.0)
    texture: str = "plain"
    tex_param: float = 0.0
    gloss: float = 0.0  # specular weight in [0, 1]

    def __post_init__(self):
        if self.texture not in TEXTURES:
            raise ValueError(f"VisualPart {self.slot}: texture={self.texture!r} not in {TEXTURES}")
        if not 0.0 <= self.gloss <= 1.0:
            raise ValueError(f"VisualPart {self.slot}: gloss={self.gloss} not in [0, 1]")
        if any(s <= 0 for s in self.size):
            raise ValueError(f"VisualPart {self.slot}: size={self.size} must be positive")


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """An object's true parameters and appearance.

    Attributes:
      half: contact half-extents (hx, hy, hz) in m; for capsules hx = hy = radius and hz the
        half-height of the visual cylinder; for spheres all three equal the radius.
      mass_kg: total mass including the two jaws. com: centre of mass in the object frame (m).
      inertia: principal moments (kg m^2) about the centre of mass, axes of the object frame.
      friction: static friction coefficient of the object surface against pad silicone.
      stiffness_n_per_mm: each jaw's spring; a two-finger pinch of springs in series through
        the object reads about this value minus contact compliance.
      crush_mm: compression (sum of both jaws) past which the grasp is an over-force outcome.
      max_compression_mm: where the jaws bottom out (joint range, sum of both jaws).
      appearance: the visible description columns of objects.csv (appearance_* keys).
    """

    object_id: str
    name: str
    category: str
    shape: str
    half: tuple[float, float, float]
    mass_kg: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]
    friction: float
    stiffness_n_per_mm: float
    crush_mm: float
    max_compression_mm: float
    parts: tuple[VisualPart, ...]
    appearance: dict
    ood_pair: str = ""

    def __post_init__(self):
        where = f"ObjectSpec {self.object_id!r}"
        if self.shape not in CONTACT_SHAPES:
            raise ValueError(f"{where}: shape={self.shape!r} not in {CONTACT_SHAPES}")
        if any(h <= 0 for h in self.half):
            raise ValueError(f"{where}: half={self.half} must be positive")
        if self.shape != "box" and abs(self.half[0] - self.half[1]) > 1e-9:
            raise ValueError(f"{where}: round shapes need hx == hy, got {self.half}")
        if not 0.005 <= self.mass_kg <= 2.0:
            raise ValueError(f"{where}: mass_kg={self.mass_kg} outside [0.005, 2]")
        if not 0.05 <= self.friction <= 2.0:
            raise ValueError(f"{where}: friction={self.friction} outside [0.05, 2]")
        if not 0.01 <= self.stiffness_n_per_mm <= 500:
            raise ValueError(
                f"{where}: stiffness_n_per_mm={self.stiffness_n_per_mm} outside [0.01, 500]"
            )
        if not 0 < self.max_compression_mm <= 2000 * self.half[0]:
            raise ValueError(
                f"{where}: max_compression_mm={self.max_compression_mm} exceeds the width"
            )
        if self.crush_mm <= 0:
            raise ValueError(f"{where}: crush_mm={self.crush_mm} must be > 0")
        if not self.parts or self.parts[0].slot not in (
            "vis_main_box",
            "vis_main_cyl",
            "vis_main_ell",
        ):
            raise ValueError(f"{where}: the first visual part must be a main slot")
        slots = [p.slot for p in self.parts]
        if len(set(slots)) != len(slots):
            raise ValueError(f"{where}: visual slots used twice: {slots}")
        missing = {
            "appearance_shape",
            "appearance_size_mm",
            "appearance_color",
            "appearance_material",
            "appearance_finish",
            "appearance_fill",
        } - set(self.appearance)
        if missing:
            raise ValueError(f"{where}: appearance lacks {sorted(missing)}")

    @property
    def deformable(self) -> bool:
        return math.isfinite(self.crush_mm)

    @property
    def width_m(self) -> float:
        """Extent along the pinch axis."""
        return 2.0 * self.half[0]


def box_inertia(mass: float, half: tuple[float, float, float]) -> tuple[float, float, float]:
    """Principal moments of a solid box of half-extents `half`."""
    hx, hy, hz = half
    return (mass * (hy**2 + hz**2) / 3, mass * (hx**2 + hz**2) / 3, mass * (hx**2 + hy**2) / 3)


def cylinder_inertia(mass: float, radius: float, half_height: float, shell: float = 0.0):
    """Principal moments of a cylinder about its centre; `shell` in [0, 1] blends towards a thin
    shell (cups, cans) from a solid (full bottles)."""
    r2, h2 = radius**2, half_height**2
    solid = (mass * (3 * r2 + 4 * h2) / 12, mass * (3 * r2 + 4 * h2) / 12, mass * r2 / 2)
    # Open thin-walled tube of length 2h: I_x = m (r^2/2 + (2h)^2/12), I_z = m r^2.
    thin = (mass * (r2 / 2 + h2 / 3), mass * (r2 / 2 + h2 / 3), mass * r2)
    return tuple((1 - shell) * s + shell * t for s, t in zip(solid, thin))


def ellipsoid_inertia(mass: float, a: float, b: float, c: float):
    """Principal moments of a solid ellipsoid with semi-axes a, b, c."""
    return (mass * (b**2 + c**2) / 5, mass * (a**2 + c**2) / 5, mass * (a**2 + b**2) / 5)
