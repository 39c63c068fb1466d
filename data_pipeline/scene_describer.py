"""The scene describer: a VLM-like description of a simulated episode, from appearance only.

It writes the kind of text the paper's VLM prompt asks for (category, geometry, size, colour,
material, surface finish, visible fill level, then hedged hypotheses for mass, stiffness and
friction) from the `PreContactView` alone: the object's ``appearance_*`` columns and category. It
never sees a property value, so its hypotheses are appearance heuristics (dense materials and big
full containers look heavy, foam looks soft, gloss looks slippery) that are right only as often as
appearance tracks the properties in the catalogue; that is what keeps the prior a prior, and why
the simulator's look-alike OOD pairs get descriptions from the same distribution.

Wording varies by template, chosen by a generator seeded with the episode id (SHA-256, not Python's
salted ``hash``), so the same episode always gets the same text on every machine.

Appearance values are read leniently, since rigs and simulators write them differently:
``appearance_size_mm`` as one number or several (``"60x60x120"``, ``"[60, 60, 120]"``);
``appearance_color`` as a name, ``#rrggbb``, or three numbers in [0, 1] or [0, 255];
``appearance_fill`` as a fraction in [0, 1], a percentage, or a word (``empty``, ``half``,
``full``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re

import numpy as np

from data_pipeline.describers import PreContactView

_PALETTE = {
    "black": (20, 20, 20),
    "white": (240, 240, 240),
    "grey": (128, 128, 128),
    "red": (200, 30, 30),
    "orange": (240, 140, 20),
    "yellow": (235, 215, 40),
    "green": (40, 160, 60),
    "blue": (40, 80, 200),
    "purple": (130, 50, 160),
    "pink": (240, 150, 180),
    "brown": (120, 75, 40),
    "beige": (215, 195, 160),
    "teal": (30, 140, 140),
}
_SHAPES = {
    "cylinder": "cylindrical",
    "box": "box-shaped",
    "cube": "cube-like",
    "sphere": "round",
    "ball": "round",
    "capsule": "capsule-like, rounded",
    "ellipsoid": "oval",
    "torus": "ring-shaped",
}
# (density-like weight factor, stiffness phrase, friction tendency) per material keyword.
# Keyword (matched at a word start, first match wins, so specific keys come first) -> (weight
# factor relative to water, stiffness phrase, friction tendency).
_MATERIALS = {
    "rigid foam": (0.1, "fairly rigid for a foam, though a firm pinch may dent it", 1),
    "soft rubber": (1.1, "soft; it should compress noticeably under a pinch", 3),
    "steel": (3.5, "rigid; it should not visibly deform", 0),
    "metal": (3.0, "rigid; it should not visibly deform under a pinch", 0),
    "alumin": (1.6, "rigid, though a thin can wall might dent under a hard squeeze", 0),
    "tin": (1.6, "rigid, though a thin can wall might dent under a hard squeeze", 0),
    "glass": (2.5, "rigid and brittle-looking", -1),
    "ceramic": (2.3, "rigid", 0),
    "stoneware": (2.3, "rigid", 0),
    "enamel": (2.3, "rigid", 0),
    "porcelain": (2.3, "rigid", 0),
    "wood": (0.8, "rigid", 1),
    "plastic": (1.0, "mostly rigid, although thin plastic walls may flex a little", -1),
    "cardboard": (0.4, "fairly stiff but likely to dent or give under a firm pinch", 1),
    "kraft": (0.3, "fairly stiff but likely to give under a firm pinch", 1),
    "paper": (0.3, "fairly stiff but likely to give under a firm pinch", 1),
    "rubber": (1.1, "moderately soft; it should compress under a firm pinch", 3),
    "silicone": (1.1, "soft and elastic", 3),
    "foam": (0.08, "very soft; it should compress easily", 1),
    "sponge": (0.08, "very soft and spongy", 1),
    "fruit": (0.9, "firm but slightly yielding, like fruit", 0),
    "peel": (0.9, "firm but slightly yielding, like fruit peel", 0),
    "skin": (0.9, "firm but slightly yielding, like fruit", 0),
    "fabric": (0.3, "soft and pliable", 1),
}
_FINISHES = {
    "gloss": -1,
    "polish": -1,
    "smooth": -1,
    "shiny": -1,
    "wax": -1,
    "metallic": -1,
    "satin": 0,
    "matte": 0,
    "matt": 0,
    "textur": 1,
    "rough": 1,
    "grip": 1,
    "rubbery": 1,
    "ribbed": 1,
    "dimpl": 1,
    "fuzzy": 1,
    "varnish": -1,
}
_CONTAINERS = r"cup|mug|bottle|can\b|cans|box|package|carton|glass|jar"
_FILL_WORDS = {"empty": 0.0, "quarter": 0.25, "half": 0.5, "three": 0.75, "full": 1.0}
_CONF = (
    ("low confidence", "a weak guess", "uncertain"),
    ("moderate confidence", "a reasonable guess", "fairly likely"),
)


def _numbers(value: object) -> list[float]:
    if isinstance(value, (int, float, np.number)) and not isinstance(value, bool):
        return [float(value)] if math.isfinite(float(value)) else []
    return [float(x) for x in re.findall(r"[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?", str(value))]


def color_name(value: object) -> str | None:
    """A colour word for a name, ``#rrggbb`` or an RGB triple (None if unreadable)."""
    text = str(value).strip().lower()
    if re.fullmatch(r"#?[0-9a-f]{6}", text):
        rgb = [int(text.lstrip("#")[i : i + 2], 16) for i in (0, 2, 4)]
    else:
        nums = _numbers(text)
        if len(nums) not in (3, 4):
            return text if re.fullmatch(r"[a-z][a-z -]*", text) else None
        scale = 255.0 if max(nums[:3]) <= 1.0 else 1.0
        rgb = [x * scale for x in nums[:3]]
    names = list(_PALETTE)
    dist = [sum((a - b) ** 2 for a, b in zip(rgb, _PALETTE[n])) for n in names]
    return names[int(np.argmin(dist))]


def fill_fraction(value: object) -> float | None:
    """Fill level in [0, 1] from a fraction, a percentage or a word (None if not a container)."""
    text = str(value).strip().lower()
    if text in ("", "none", "n/a", "na", "nan", "-"):
        return None
    for word, frac in _FILL_WORDS.items():
        if word in text:
            return frac
    nums = _numbers(text)
    if not nums:
        return None
    frac = nums[0] / 100.0 if nums[0] > 1.0 else nums[0]
    return min(max(frac, 0.0), 1.0)


def _lookup(table: dict, text: str):
    return next((v for k, v in table.items() if re.search(r"\b" + k, text)), None)


def _tendency(text: str) -> int:
    """Sum of the friction tendencies of every finish word in ``text`` (gloss -1, rough +1, ...)."""
    return sum(v for k, v in _FINISHES.items() if re.search(r"\b" + k, text))


@dataclasses.dataclass(frozen=True)
class SceneDescriber:
    """Templated appearance-only describer (`Describer` protocol); ``name`` is ``"scene"``."""

    name: str = "scene"

    def describe(self, view: PreContactView) -> str:
        seed = int.from_bytes(hashlib.sha256(view.episode_id.encode()).digest()[:8], "little")
        rng = np.random.default_rng(seed)
        pick = lambda options: options[int(rng.integers(len(options)))]
        a = view.appearance
        category = view.category.replace("_", " ")
        shape = str(a.get("appearance_shape", "")).strip().lower()
        material = str(a.get("appearance_material", "")).strip().lower()
        finish = str(a.get("appearance_finish", "")).strip().lower()
        colour = color_name(a["appearance_color"]) if "appearance_color" in a else None
        dims = [d for d in _numbers(a.get("appearance_size_mm", "")) if d > 0]
        fill = fill_fraction(a.get("appearance_fill", ""))
        hand = "robot hand" if view.embodiment == "robot" else "gloved hand"

        parts = [
            pick(
                (
                    f"Five pre-contact frames show the {hand} approaching an object.",
                    f"Before contact, the wrist camera sees the {hand} moving towards an object.",
                    f"The frames were taken before the {hand} touches the object.",
                )
            )
        ]
        parts.append(
            pick(
                (
                    f"It appears to belong to the {category} category.",
                    f"The object looks like an item from the {category} category.",
                    f"Visually it fits the {category} category.",
                )
            )
        )
        geometry = _SHAPES.get(shape, f"{shape}-shaped" if shape else "")
        size = ""
        if dims:
            cm = " x ".join(f"{d / 10:.0f}" if d >= 20 else f"{d / 10:.1f}" for d in dims[:3])
            word = "small" if max(dims) < 70 else "medium-sized" if max(dims) < 140 else "large"
            size = f"{word}, roughly {cm} cm"
        if geometry or size:
            parts.append(
                pick(
                    (
                        f"It is {', '.join(p for p in (geometry, size) if p)}.",
                        f"Geometry: {' and '.join(p for p in (geometry, size) if p)}.",
                    )
                )
            )
        surface = [p for p in (colour, finish, material) if p]
        if surface:
            parts.append(
                pick(
                    (
                        f"The surface looks {' '.join(surface)}.",
                        f"It has a {' '.join(surface)} appearance.",
                        f"Visible material cues: {', '.join(surface)}.",
                    )
                )
            )
        if fill is not None:
            level = (
                "empty"
                if fill < 0.1
                else "about a quarter full"
                if fill < 0.375
                else "about half full"
                if fill < 0.625
                else "mostly full"
                if fill < 0.9
                else "full"
            )
            parts.append(
                pick(
                    (
                        f"The visible fill level suggests it is {level}.",
                        f"It looks {level}.",
                        f"Fill-state cue: {level}.",
                    )
                )
            )

        mat = _lookup(_MATERIALS, material)
        informed = int(mat is not None and bool(dims))
        hyps = []
        if dims:
            volume = math.prod((dims + dims[-1:] * 2)[:3]) / 1000.0  # cm^3 of the bounding box
            density = mat[0] if mat else 1.0
            # Containers (a fill cue, or a container-like category) are mostly air plus content.
            container = fill is not None or re.search(_CONTAINERS, view.category.lower())
            hollow = 0.15 if container else 0.5
            grams = volume * (density * hollow + (fill or 0.0) * 0.6)
            mass = "low" if grams < 120 else "medium" if grams < 450 else "high"
            hyps.append(f"mass probably {mass} ({pick(_CONF[informed])})")
        else:
            hyps.append(f"mass hard to judge from appearance ({pick(_CONF[0])})")
        if mat:
            hyps.append(f"stiffness: {mat[1]} ({pick(_CONF[1])})")
        else:
            hyps.append(f"stiffness unclear from the images ({pick(_CONF[0])})")
        slip = (mat[2] if mat else 0) + _tendency(f"{finish} {material}")
        friction = "low" if slip < 0 else "medium" if slip < 2 else "high"
        hyps.append(f"friction coefficient likely {friction} ({pick(_CONF[int(bool(finish))])})")
        order = rng.permutation(len(hyps))
        parts.append(
            pick(
                (
                    "Hypotheses from appearance only: ",
                    "Tentative priors: ",
                    "Guesses that contact must confirm: ",
                )
            )
            + "; ".join(hyps[i] for i in order)
            + "."
        )
        return " ".join(parts)
