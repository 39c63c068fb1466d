"""The 72-object catalogue: seven categories of everyday objects with known true properties.

60 objects stand for the paper's human dataset (at least 8 per category: 9 cups and mugs,
bottles, boxes and packages and rubber toys, 8 cans, fruit and sponges and foam); the other 12 are
the six out-of-distribution look-alike pairs, which the paper keeps out of pretraining and
policy training (`data_pipeline.splits` leaves them out of every split by default).

Each entry gives a look (shape, size, colour, material, finish, fill) and nominal physical
properties; a seed jitters sizes (log-normal, sigma 0.04) and, more strongly, the properties a
camera cannot see (log-normal: mass 0.08 where a fill level shows, up to 0.4 for opaque
containers, `_mass_spread`; stiffness 0.2, friction 0.28; OOD pairs 0.05, `_HIDDEN_SPREAD`)
and picks colours, so catalogues differ across seeds while each object stays recognisable.
Properties spread widely inside every category, and appearance predicts them only loosely: colour is
random, finish follows friction only part of the time, and six pairs of objects look identical
while differing in mass, stiffness or friction (tagged `ood_pair`; the two members of a pair share
every appearance value and every drawn part).

Units in the tables: millimetres, grams, N/mm. Contact shapes: cups, bottles and cans are
capsules (cylindrical sides), boxes, sponges and bricks are boxes, fruit and balls are spheres.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vitacphys_jax.sim.objects import (
    NO_CRUSH,
    ObjectSpec,
    VisualPart,
    box_inertia,
    cylinder_inertia,
    ellipsoid_inertia,
)

CATEGORIES = (
    "cups_mugs",
    "bottles",
    "boxes_packages",
    "cans",
    "fruit",
    "sponges_foam",
    "rubber_toys",
)

COLOURS = {
    "white": (0.92, 0.92, 0.90),
    "cream": (0.93, 0.88, 0.74),
    "red": (0.78, 0.12, 0.12),
    "orange": (0.93, 0.50, 0.10),
    "yellow": (0.95, 0.82, 0.18),
    "green": (0.20, 0.62, 0.25),
    "teal": (0.10, 0.55, 0.55),
    "blue": (0.15, 0.35, 0.80),
    "navy": (0.10, 0.14, 0.40),
    "purple": (0.50, 0.25, 0.65),
    "pink": (0.93, 0.50, 0.65),
    "brown": (0.48, 0.30, 0.16),
    "grey": (0.50, 0.50, 0.52),
    "black": (0.10, 0.10, 0.11),
    "silver": (0.75, 0.76, 0.78),
}


@dataclasses.dataclass(frozen=True)
class Entry:
    """A catalogue line: nominal values, before the seed's jitter."""

    key: str
    name: str
    category: str
    look: (
        str  # builder: mug, cup, glass, bottle, box, carton, can, fruit, sponge, ball, duck, brick
    )
    dims_mm: tuple[float, float, float]  # (x pinch width, y depth, z height)
    mass_g: float
    stiffness: float  # N/mm, jaw spring
    friction: float
    crush_mm: float  # NO_CRUSH for rigid objects
    material: str
    finish: str
    fill: str = ""
    colours: tuple[str, ...] = ("white",)  # candidates; the seed picks one
    ood_pair: str = ""


R = NO_CRUSH
# fmt: off
ENTRIES = (
    # cups and mugs ------------------------------------------------------------------------
    Entry("mug_ceramic", "ceramic mug", "cups_mugs", "mug", (82, 82, 95), 320, 60, 0.55, R,
        "glossy ceramic", "smooth", colours=("white", "cream", "red", "blue")),
    Entry("mug_stoneware", "stoneware mug", "cups_mugs", "mug", (86, 86, 100), 420, 60, 0.90, R,
        "matte stoneware", "textured", colours=("grey", "brown", "teal")),
    Entry("mug_enamel", "enamel camping mug", "cups_mugs", "mug", (80, 80, 80), 180, 45, 0.45, R,
        "glossy enamel", "smooth", colours=("white", "navy", "green")),
    Entry("travel_mug", "steel travel mug", "cups_mugs", "cup", (75, 75, 170), 280, 50, 0.40, R,
        "brushed steel", "smooth", colours=("silver", "black")),
    Entry("paper_cup", "paper coffee cup", "cups_mugs", "cup", (80, 80, 95), 12, 0.6, 0.70, 4.0,
        "matte paper", "smooth", colours=("white", "brown")),
    Entry("party_cup", "plastic party cup", "cups_mugs", "cup", (88, 88, 115), 14, 0.35, 0.50, 5.0,
        "matte plastic", "ribbed", colours=("red", "blue")),
    Entry("glass_tumbler", "glass tumbler", "cups_mugs", "glass", (72, 72, 100), 250, 80, 0.35, R,
        "translucent glass", "smooth", colours=("white",)),
    Entry("espresso_cup", "espresso cup", "cups_mugs", "mug", (62, 62, 60), 110, 60, 0.50, R,
        "glossy ceramic", "smooth", colours=("white", "black", "red")),
    Entry("silicone_cup", "silicone travel cup", "cups_mugs", "cup", (75, 75, 90), 60, 1.2, 1.40,
        8.0, "matte silicone", "textured", colours=("teal", "pink", "grey")),
    # bottles ------------------------------------------------------------------------------
    Entry("water_full", "water bottle (full)", "bottles", "bottle", (66, 66, 220), 520, 9.0, 0.45,
        8.0, "translucent plastic", "ribbed", "full", ("blue", "white")),
    Entry("water_half", "water bottle (half)", "bottles", "bottle", (66, 66, 220), 270, 2.5, 0.45,
        7.0, "translucent plastic", "ribbed", "half", ("blue", "white")),
    Entry("water_empty", "water bottle (empty)", "bottles", "bottle", (66, 66, 220), 22, 0.5, 0.45,
        6.0, "translucent plastic", "ribbed", "empty", ("blue", "white")),
    Entry("glass_bottle", "glass bottle", "bottles", "bottle", (60, 60, 240), 480, 80, 0.30, R,
        "translucent glass", "smooth", "empty", ("green", "brown")),
    Entry("shampoo", "shampoo bottle", "bottles", "bottle", (55, 55, 190), 300, 2.5, 0.35, 6.0,
        "glossy plastic", "smooth", colours=("pink", "purple", "yellow")),
    Entry("sports_bottle", "ribbed sports bottle", "bottles", "bottle", (72, 72, 230), 350, 4.0,
        1.10, 6.0, "matte plastic", "ribbed", colours=("black", "orange", "green")),
    Entry("soda_bottle", "soda bottle", "bottles", "bottle", (62, 62, 200), 600, 10.0, 0.50, 6.0,
        "translucent plastic", "smooth", "full", ("green",)),
    Entry("flask_full", "insulated flask", "bottles", "bottle", (70, 70, 240), 750, 50, 0.60, R,
        "brushed steel", "smooth", colours=("silver", "navy"), ood_pair="ood_flask"),
    Entry("flask_empty", "insulated flask", "bottles", "bottle", (70, 70, 240), 260, 50, 0.60, R,
        "brushed steel", "smooth", colours=("silver", "navy"), ood_pair="ood_flask"),
    # boxes and packages -------------------------------------------------------------------
    Entry("cereal_box", "cereal box", "boxes_packages", "box", (60, 190, 260), 380, 4.0, 0.75, 5.0,
        "matte cardboard", "smooth", colours=("yellow", "red", "blue")),
    Entry("tea_box", "tea box", "boxes_packages", "box", (70, 130, 75), 90, 3.0, 0.50, 4.0,
        "glossy cardboard", "smooth", colours=("green", "red", "purple")),
    Entry("tissue_box", "tissue box", "boxes_packages", "box", (88, 115, 105), 150, 1.5, 0.80, 6.0,
        "matte cardboard", "textured", colours=("white", "pink", "blue")),
    Entry("hardcover_book", "hardcover book", "boxes_packages", "box", (40, 160, 240), 650, 40,
        0.55, R, "glossy paper", "smooth", colours=("navy", "red", "black")),
    Entry("wooden_box", "wooden keepsake box", "boxes_packages", "box", (60, 60, 45), 140, 60, 0.60,
        R, "varnished wood", "smooth", colours=("brown",)),
    Entry("milk_carton", "milk carton", "boxes_packages", "carton", (70, 70, 200), 1000, 5.0, 0.45,
        4.0, "coated cardboard", "smooth", "full", ("white", "blue")),
    Entry("food_tub", "plastic food container", "boxes_packages", "box", (85, 120, 60), 60, 2.0,
        0.40, 5.0, "translucent plastic", "smooth", "empty", ("white",)),
    Entry("parcel_heavy", "kraft paper parcel", "boxes_packages", "box", (80, 110, 80), 900, 12,
        0.90, 5.0, "matte kraft paper", "textured", colours=("brown",), ood_pair="ood_parcel"),
    Entry("parcel_light", "kraft paper parcel", "boxes_packages", "box", (80, 110, 80), 110, 12,
        0.90, 5.0, "matte kraft paper", "textured", colours=("brown",), ood_pair="ood_parcel"),
    # cans ---------------------------------------------------------------------------------
    Entry("soda_can", "soda can", "cans", "can", (66, 66, 122), 370, 8.0, 0.35, 2.0,
        "glossy aluminium", "smooth", colours=("red", "silver", "blue")),
    Entry("empty_can", "empty drink can", "cans", "can", (66, 66, 122), 15, 1.2, 0.35, 2.0,
        "glossy aluminium", "smooth", colours=("green", "orange", "yellow")),
    Entry("soup_can", "soup can", "cans", "can", (74, 74, 110), 430, 60, 0.60, R,
        "matte paper label", "smooth", colours=("red", "white", "orange")),
    Entry("tuna_can", "tuna can", "cans", "can", (85, 85, 42), 185, 70, 0.40, R, "glossy tin",
        "ribbed", colours=("blue", "yellow")),
    Entry("paint_can", "paint can", "cans", "can", (88, 88, 100), 800, 70, 0.50, R, "brushed tin",
        "smooth", colours=("silver",)),
    Entry("spray_can", "spray can", "cans", "can", (52, 52, 190), 260, 40, 0.30, R,
        "glossy aluminium", "smooth", colours=("black", "white", "red")),
    Entry("can_coated_slick", "coated can", "cans", "can", (70, 70, 115), 350, 30, 0.28, R,
        "matte coated metal", "smooth", colours=("grey",), ood_pair="ood_can"),
    Entry("can_coated_grip", "coated can", "cans", "can", (70, 70, 115), 350, 30, 1.25, R,
        "matte coated metal", "smooth", colours=("grey",), ood_pair="ood_can"),
    # fruit --------------------------------------------------------------------------------
    Entry("apple_red", "red apple", "fruit", "fruit", (78, 78, 74), 190, 12, 0.60, 2.0, "waxy skin",
        "smooth", colours=("red",)),
    Entry("orange", "orange", "fruit", "fruit", (75, 75, 72), 180, 4.0, 0.90, 4.0, "dimpled peel",
        "textured", colours=("orange",)),
    Entry("lemon", "lemon", "fruit", "fruit", (60, 80, 58), 110, 5.0, 0.80, 3.0, "dimpled peel",
        "textured", colours=("yellow",)),
    Entry("peach", "peach", "fruit", "fruit", (70, 70, 68), 150, 1.0, 1.30, 3.0, "fuzzy skin",
        "textured", colours=("orange", "pink")),
    Entry("tomato", "tomato", "fruit", "fruit", (65, 65, 55), 110, 0.8, 0.50, 3.0, "glossy skin",
        "smooth", colours=("red",)),
    Entry("kiwi", "kiwi fruit", "fruit", "fruit", (55, 70, 52), 80, 2.0, 1.20, 3.0, "fuzzy skin",
        "textured", colours=("brown",)),
    Entry("apple_waxed", "green apple", "fruit", "fruit", (76, 76, 72), 170, 12, 0.30, 2.0,
        "waxy skin", "smooth", colours=("green",), ood_pair="ood_apple"),
    Entry("apple_matte", "green apple", "fruit", "fruit", (76, 76, 72), 170, 12, 1.05, 2.0,
        "waxy skin", "smooth", colours=("green",), ood_pair="ood_apple"),
    # sponges and foam ---------------------------------------------------------------------
    Entry("kitchen_sponge", "kitchen sponge", "sponges_foam", "sponge", (70, 110, 45), 12, 0.15,
        1.10, 28, "open-cell foam", "textured", colours=("yellow", "pink", "blue")),
    Entry("car_sponge", "car wash sponge", "sponges_foam", "sponge", (90, 150, 60), 30, 0.10, 1.00,
        34, "open-cell foam", "textured", colours=("yellow", "blue")),
    Entry("foam_cube", "foam cube", "sponges_foam", "box", (60, 60, 60), 15, 0.25, 0.90, 22,
        "matte foam", "smooth", colours=("blue", "green", "red")),
    Entry("memory_foam", "memory foam block", "sponges_foam", "box", (70, 100, 50), 40, 0.08, 1.30,
        26, "matte foam", "smooth", colours=("white", "grey")),
    Entry("makeup_sponge", "makeup sponge", "sponges_foam", "ball", (50, 50, 50), 10, 0.20, 1.20,
        18, "matte foam", "smooth", colours=("pink", "cream")),
    Entry("packing_foam", "polystyrene block", "sponges_foam", "box", (80, 80, 80), 20, 3.0, 0.70,
        3.0, "rigid foam", "textured", colours=("white",)),
    Entry("foam_firm", "grey foam cube", "sponges_foam", "box", (65, 65, 65), 25, 2.0, 0.90, 10,
        "matte foam", "textured", colours=("grey",), ood_pair="ood_foam"),
    Entry("foam_soft", "grey foam cube", "sponges_foam", "box", (65, 65, 65), 25, 0.12, 0.90, 22,
        "matte foam", "textured", colours=("grey",), ood_pair="ood_foam"),
    # rubber toys --------------------------------------------------------------------------
    Entry("rubber_duck", "rubber duck", "rubber_toys", "duck", (70, 90, 60), 60, 0.6, 1.00, 12,
        "glossy rubber", "smooth", colours=("yellow",)),
    Entry("squeaky_ball", "squeaky ball", "rubber_toys", "ball", (65, 65, 65), 40, 0.4, 1.20, 15,
        "matte rubber", "textured", colours=("green", "blue", "purple")),
    Entry("stress_ball", "stress ball", "rubber_toys", "ball", (62, 62, 62), 45, 0.15, 1.40, 20,
        "soft rubber", "smooth", colours=("red", "yellow", "blue")),
    Entry("bouncy_ball", "bouncy ball", "rubber_toys", "ball", (50, 50, 50), 70, 10, 1.00, 3.0,
        "glossy rubber", "smooth", colours=("purple", "orange", "teal")),
    Entry("rubber_frog", "rubber frog", "rubber_toys", "duck", (60, 80, 45), 90, 1.5, 1.30, 8.0,
        "matte rubber", "textured", colours=("green",)),
    Entry("dog_bone", "rubber dog bone", "rubber_toys", "brick", (45, 130, 40), 110, 2.5, 1.10, 6.0,
        "matte rubber", "ribbed", colours=("orange", "blue")),
    Entry("rubber_brick", "soft toy brick", "rubber_toys", "brick", (60, 60, 60), 70, 3.0, 1.00,
        5.0, "matte rubber", "smooth", colours=("red", "yellow", "blue", "green")),
    Entry("ball_hard", "red rubber ball", "rubber_toys", "ball", (66, 66, 66), 120, 8.0, 1.00, 3.0,
        "matte rubber", "smooth", colours=("red",), ood_pair="ood_ball"),
    Entry("ball_soft", "red rubber ball", "rubber_toys", "ball", (66, 66, 66), 120, 0.3, 1.00, 16,
        "matte rubber", "smooth", colours=("red",), ood_pair="ood_ball"),
    # second batch: two more objects in every category but cups and mugs (60 non-OOD in all).
    # Appended, not filed under their categories: make_catalogue draws from one rng in table
    # order, so the objects above keep the sizes, colours and properties they had without them.
    Entry("ketchup_bottle", "squeeze sauce bottle", "bottles", "bottle", (60, 60, 190), 560, 4.0,
        0.60, 10, "matte plastic", "smooth", colours=("red", "yellow")),
    Entry("pill_bottle", "pill bottle", "bottles", "bottle", (45, 45, 95), 70, 15, 0.45, 2.5,
        "matte plastic", "smooth", colours=("white", "orange")),
    Entry("juice_box", "juice box", "boxes_packages", "carton", (40, 63, 105), 215, 4.0, 0.60, 4.0,
        "coated cardboard", "smooth", "full", ("orange", "green", "yellow")),
    Entry("pasta_box", "spaghetti box", "boxes_packages", "box", (42, 75, 265), 520, 6.0, 0.55, 5.0,
        "glossy cardboard", "smooth", colours=("blue", "yellow", "red")),
    Entry("coffee_tin", "coffee tin", "cans", "can", (86, 86, 140), 430, 45, 0.45, R,
        "matte printed tin", "smooth", colours=("red", "black", "navy")),
    Entry("ball_tube", "tennis ball can", "cans", "can", (72, 72, 250), 210, 8.0, 0.55, 4.0,
        "glossy plastic", "smooth", colours=("yellow", "white")),
    Entry("mango", "mango", "fruit", "fruit", (70, 95, 65), 200, 4.0, 0.75, 6.0, "waxy skin",
        "smooth", colours=("green", "orange", "red")),
    Entry("plum", "plum", "fruit", "fruit", (54, 54, 50), 65, 5.0, 0.45, 2.5, "glossy skin",
        "smooth", colours=("purple", "red")),
    Entry("bath_pouf", "mesh bath pouf", "sponges_foam", "ball", (85, 85, 80), 35, 0.05, 1.20, 30,
        "mesh netting", "textured", colours=("pink", "blue", "purple", "teal")),
    Entry("yoga_block", "foam yoga block", "sponges_foam", "box", (76, 150, 230), 200, 4.0, 1.20,
        8.0, "dense foam", "textured", colours=("purple", "blue", "grey")),
    Entry("lacrosse_ball", "solid rubber ball", "rubber_toys", "ball", (64, 64, 64), 145, 20, 1.20,
        3.0, "matte rubber", "smooth", colours=("white", "orange", "yellow")),
    Entry("rubber_pig", "squeaky vinyl pig", "rubber_toys", "duck", (65, 90, 55), 75, 0.9, 0.60, 14,
        "glossy vinyl", "smooth", colours=("pink",)),
)
# fmt: on


def _rgba(name: str, alpha: float = 1.0, shade: float = 1.0) -> tuple[float, float, float, float]:
    r, g, b = COLOURS[name]
    return (min(r * shade, 1.0), min(g * shade, 1.0), min(b * shade, 1.0), alpha)


_FINISH_TEXTURE = {"smooth": "plain", "textured": "speckle", "ribbed": "stripes"}
_GLOSS = {"glossy": 0.6, "translucent": 0.5, "brushed": 0.35, "varnished": 0.4, "waxy": 0.45}


def _gloss(material: str) -> float:
    return _GLOSS.get(material.split()[0], 0.05)


def _parts(e: Entry, dims_m, colour: str, rng: np.random.Generator) -> tuple[VisualPart, ...]:
    """The drawn primitives of one entry (object frame, centre of the bounding box at 0)."""
    w, d, h = dims_m
    rgba = _rgba(colour, alpha=1.0)
    tex = _FINISH_TEXTURE[e.finish]
    gloss = _gloss(e.material)
    second = (
        _rgba("white")
        if colour in ("black", "navy", "brown", "red", "blue", "purple")
        else _rgba("black")
    )
    if e.look in ("mug", "cup", "glass"):
        main = VisualPart(
            "vis_main_cyl",
            (w / 2, h / 2),
            rgba=rgba,
            rgba2=second,
            texture=tex,
            tex_param=14.0,
            gloss=gloss,
        )
        parts = [main]
        if e.look == "mug":
            parts.append(
                VisualPart(
                    "vis_acc_box",
                    (0.006, 0.012, 0.32 * h),
                    pos=(0.0, d / 2 + 0.010, 0.02 * h),
                    rgba=rgba,
                    gloss=gloss,
                )
            )
        rim = _rgba("silver") if e.material == "brushed steel" else _rgba(colour, shade=0.85)
        # The rim stands 1 mm proud of the body, so their top faces are not coplanar.
        parts.append(
            VisualPart(
                "vis_acc_cyl_a",
                (w / 2 + 0.0015, 0.004),
                pos=(0.0, 0.0, h / 2 - 0.003),
                rgba=rim,
                gloss=gloss,
            )
        )
        if e.look == "glass":
            parts[0] = dataclasses.replace(
                main,
                rgba=(0.80, 0.88, 0.90, 1.0),
                texture="fill",
                tex_param=0.0,
                rgba2=(0.8, 0.88, 0.9, 1.0),
            )
        return tuple(parts)
    if e.look == "bottle":
        body_h = 0.74 * h
        fill = {"full": 0.92, "half": 0.5, "empty": 0.0}.get(e.fill, 0.0)
        translucent = e.material.startswith("translucent")
        liquid = (
            (0.55, 0.70, 0.90, 1.0) if colour in ("blue", "white") else _rgba(colour, shade=0.6)
        )
        main = VisualPart(
            "vis_main_cyl",
            (w / 2, body_h / 2),
            pos=(0.0, 0.0, -h / 2 + body_h / 2),
            rgba=_rgba(colour, shade=1.15) if translucent else rgba,
            rgba2=liquid if translucent else second,
            texture="fill" if translucent else ("band" if tex == "plain" else tex),
            tex_param=fill if translucent else (0.35 if tex == "plain" else 10.0),
            gloss=gloss,
        )
        neck = VisualPart(
            "vis_acc_cyl_a",
            (0.42 * w / 2, 0.13 * h),
            pos=(0.0, 0.0, -h / 2 + body_h + 0.10 * h),
            rgba=main.rgba,
            gloss=gloss,
        )
        cap = VisualPart(
            "vis_acc_cyl_b",
            (0.46 * w / 2, 0.03 * h),
            pos=(0.0, 0.0, h / 2 - 0.03 * h),
            rgba=_rgba(rng.choice(["white", "black", "red", "blue"])),
            gloss=0.2,
        )
        shoulder = VisualPart(
            "vis_acc_ell",
            (w / 2, w / 2, 0.10 * h),
            pos=(0.0, 0.0, -h / 2 + body_h),
            rgba=main.rgba,
            gloss=gloss,
        )
        return (main, neck, cap, shoulder)
    if e.look in ("box", "carton", "sponge", "brick"):
        tex_box = "checker" if (e.look == "box" and "cardboard" in e.material) else tex
        main = VisualPart(
            "vis_main_box",
            (w / 2, d / 2, h / 2),
            rgba=rgba,
            rgba2=second,
            texture=tex_box,
            tex_param=4.0 if tex_box == "checker" else 12.0,
            gloss=gloss,
        )
        parts = [main]
        if e.look == "sponge":
            parts.append(
                VisualPart(
                    "vis_acc_box",
                    (w / 2 * 0.98, d / 2 * 0.98, 0.12 * h),
                    pos=(0.0, 0.0, h / 2 - 0.06 * h),
                    rgba=_rgba("green", shade=0.7),
                    texture="speckle",
                    tex_param=20.0,
                )
            )
        if e.look == "carton":
            parts.append(
                VisualPart(
                    "vis_acc_box",
                    (w / 2 * 0.7, 0.004, 0.08 * h),
                    pos=(0.0, 0.0, h / 2 + 0.04 * h),
                    euler=(0.0, 0.0, 0.0),
                    rgba=rgba,
                )
            )
        if "kraft" in e.material:
            parts.append(
                VisualPart(
                    "vis_acc_box",
                    (w / 2 + 0.0008, 0.012, h / 2 + 0.0008),
                    rgba=_rgba("cream", shade=0.9),
                )
            )
        return tuple(parts)
    if e.look == "can":
        main = VisualPart(
            "vis_main_cyl",
            (w / 2, h / 2),
            rgba=rgba,
            rgba2=second,
            texture="band" if tex == "plain" else tex,
            tex_param=0.45 if tex == "plain" else 18.0,
            gloss=gloss,
        )
        lid = VisualPart(
            "vis_acc_cyl_a",
            (0.94 * w / 2, 0.003),
            pos=(0.0, 0.0, h / 2 + 0.002),
            rgba=_rgba("silver"),
            gloss=0.5,
        )
        return (main, lid)
    if e.look in ("fruit", "ball"):
        main = VisualPart(
            "vis_main_ell",
            (w / 2, d / 2, h / 2),
            rgba=rgba,
            rgba2=_rgba(colour, shade=0.75),
            texture=tex if tex != "stripes" else "plain",
            tex_param=30.0,
            gloss=gloss,
        )
        if e.look == "fruit":
            stem = VisualPart(
                "vis_acc_cyl_a",
                (0.0025, 0.008),
                pos=(0.0, 0.0, h / 2 + 0.004),
                rgba=_rgba("brown", shade=0.7),
            )
            leaf = VisualPart(
                "vis_acc_ell",
                (0.004, 0.012, 0.002),
                pos=(0.0, 0.008, h / 2 + 0.006),
                euler=(0.3, 0.0, 0.0),
                rgba=_rgba("green", shade=0.8),
            )
            return (main, stem, leaf)
        return (main,)
    if e.look == "duck":
        body = VisualPart(
            "vis_main_ell",
            (w / 2, d / 2, h / 2 * 0.8),
            pos=(0.0, 0.0, -0.1 * h),
            rgba=rgba,
            rgba2=_rgba(colour, shade=0.8),
            texture=tex if tex != "stripes" else "plain",
            tex_param=20.0,
            gloss=gloss,
        )
        head = VisualPart(
            "vis_acc_ell",
            (0.26 * w, 0.26 * w, 0.26 * w),
            pos=(0.0, 0.25 * d, 0.42 * h),
            rgba=rgba,
            gloss=gloss,
        )
        beak = VisualPart(
            "vis_acc_box",
            (0.06 * w, 0.06 * d, 0.03 * h),
            pos=(0.0, 0.25 * d + 0.26 * w, 0.40 * h),
            rgba=_rgba("orange"),
        )
        return (body, head, beak)
    raise ValueError(f"catalogue entry {e.key}: unknown look {e.look!r}")


def _inertia(e: Entry, shape: str, mass: float, dims_m, fill: str) -> tuple[tuple, tuple]:
    """(inertia, centre of mass) of an entry; liquids sit low in partly filled bottles."""
    w, d, h = dims_m
    if shape == "box":
        return box_inertia(mass, (w / 2, d / 2, h / 2)), (
            0.0,
            0.0,
            -0.05 * h if e.look == "carton" else 0.0,
        )
    if shape == "capsule":
        shell = {"full": 0.0, "half": 0.4}.get(fill, 1.0 if e.mass_g < 100 else 0.5)
        com_z = {"half": -0.2 * h, "full": -0.04 * h}.get(
            fill, -0.03 * h if e.look == "mug" else 0.0
        )
        return cylinder_inertia(mass, w / 2, h / 2, shell), (0.0, 0.0, com_z)
    return ellipsoid_inertia(mass, w / 2, d / 2, h / 2), (0.0, 0.0, 0.0)


_SHAPE = {
    "mug": "capsule", "cup": "capsule", "glass": "capsule", "bottle": "capsule", "can": "capsule",
    "box": "box", "carton": "box", "sponge": "box", "brick": "box",
    "fruit": "sphere", "ball": "sphere", "duck": "sphere",
}  # fmt: skip


FINISHES = ("smooth", "textured", "ribbed")
FINISH_SWAP = 0.35
_HIDDEN_SPREAD = {
    "stiffness": 0.2,
    "friction": 0.28,
    "ood": {"mass": 0.05, "stiffness": 0.05, "friction": 0.05},
}


def _mass_spread(e: Entry) -> float:
    """Log-normal spread of mass around the nominal: wide where contents are hidden."""
    if e.fill in ("full", "half", "empty"):
        return 0.08  # the fill level is visible
    if e.look in ("box", "carton", "can", "bottle"):
        return 0.4  # opaque containers: unknown contents
    if e.look in ("mug", "cup", "glass"):
        return 0.2
    return 0.18


def make_catalogue(seed: int = 0) -> tuple[ObjectSpec, ...]:
    """The 72 objects for `seed` (deterministic): jittered sizes, properties and colours.

    One rng draws for every entry in `ENTRIES` order, so an entry's draws depend on the entries
    before it: entries are appended, never inserted, to keep the existing objects as they were.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 4]))
    pair_draws: dict[str, tuple] = {}
    specs = []
    for e in ENTRIES:
        # One look per OOD pair: both members reuse the first member's size and colour draws.
        if e.ood_pair and e.ood_pair in pair_draws:
            size_jit, colour, part_seed, finish = pair_draws[e.ood_pair]
        else:
            size_jit = np.exp(rng.normal(0.0, 0.04, 3))
            colour = str(rng.choice(e.colours))
            part_seed = int(rng.integers(2**31))
            # A finish that does not follow the material (a rubbery coating, a glossy print...)
            finish = str(rng.choice(FINISHES)) if rng.random() < FINISH_SWAP else e.finish
            if e.ood_pair:
                pair_draws[e.ood_pair] = (size_jit, colour, part_seed, finish)
        dims_m = tuple(float(v) / 1000.0 * float(j) for v, j in zip(e.dims_mm, size_jit))
        w, d, h = dims_m
        w = min(w, 0.088)  # the open hand spans ~110 mm between pads
        shape = _SHAPE[e.look]
        if shape == "capsule":
            d = w  # cylinders are round
        dims_m = (w, d, h)
        # What the camera cannot see varies most: contents of opaque containers, surface
        # condition (coatings, dust, moisture), wall thickness. OOD pairs keep their designed
        # difference (they already differ in exactly one property).
        spread = _HIDDEN_SPREAD["ood"] if e.ood_pair else _HIDDEN_SPREAD
        mass_sigma = spread["mass"] if e.ood_pair else _mass_spread(e)
        mass_g = float(np.clip(e.mass_g * np.exp(rng.normal(0.0, mass_sigma)), 8.0, 1100.0))
        stiff = e.stiffness * float(np.exp(rng.normal(0.0, spread["stiffness"])))
        fric = float(np.clip(e.friction * np.exp(rng.normal(0.0, spread["friction"])), 0.2, 1.5))
        half = (
            (w / 2, w / 2, w / 2)
            if shape == "sphere"
            else ((w / 2, w / 2, h / 2) if shape == "capsule" else (w / 2, d / 2, h / 2))
        )
        mass = mass_g / 1000.0
        inertia, com = _inertia(e, shape, mass, dims_m, e.fill)
        crush = e.crush_mm
        if math.isfinite(crush):
            max_comp = min(1.6 * crush, 0.7 * w * 1000.0)
        else:
            max_comp = 0.6  # rigid: jaws bottom out within 0.6 mm
        parts = _parts(
            dataclasses.replace(e, finish=finish), dims_m, colour, np.random.default_rng(part_seed)
        )
        shape_word = {
            "capsule": "cylinder",
            "box": "box",
            "sphere": "sphere" if e.look == "ball" else "ellipsoid",
        }[shape]
        appearance = {
            "appearance_shape": shape_word,
            "appearance_size_mm": "x".join(f"{v * 1000:.0f}" for v in dims_m),
            "appearance_color": colour,
            "appearance_material": e.material,
            "appearance_finish": finish,
            "appearance_fill": e.fill,
        }
        specs.append(
            ObjectSpec(
                object_id=e.key,
                name=e.name,
                category=e.category,
                shape=shape,
                half=half,
                mass_kg=mass,
                com=com,
                inertia=inertia,
                friction=fric,
                stiffness_n_per_mm=stiff,
                crush_mm=crush,
                max_compression_mm=max_comp,
                parts=parts,
                appearance=appearance,
                ood_pair=e.ood_pair,
            )
        )
    return tuple(specs)


def subset(specs, per_category: int, include_ood: bool = True) -> tuple[ObjectSpec, ...]:
    """The first `per_category` non-OOD objects of every category, plus (optionally) the first OOD
    pair found, in catalogue order. Used by small presets; with `per_category <= 6` the objects
    come from the first batch of `ENTRIES` only, so the second batch leaves such subsets alone."""
    out, counts, pair = [], {c: 0 for c in CATEGORIES}, None
    for s in specs:
        if s.ood_pair:
            if include_ood and (pair is None or s.ood_pair == pair):
                pair = s.ood_pair
                out.append(s)
            continue
        if counts[s.category] < per_category:
            counts[s.category] += 1
            out.append(s)
    return tuple(out)
