"""The dataset-level label ontology (paper: "Dataset Overview"), pure maths.

Mass and friction become low / medium / high classes: one-dimensional k-means with three
clusters is fitted once on all objects' measured means, the ordered centroids define the classes
and the midpoints between adjacent centroids are the fixed class boundaries. The k-means here is
the exact optimum (dynamic programming over the sorted values), so it has no seed and no local
minima: the same values always give the same boundaries. Stiffness, a regression target, gets ten
quantile bins for the policy's property token.
"""

from __future__ import annotations

import dataclasses
import sys
from itertools import pairwise
from typing import Any

import numpy as np

N_CLASSES = 3
N_STIFFNESS_BINS = 10
CLASS_NAMES = ("low", "medium", "high")


def kmeans_1d(values, k: int = N_CLASSES) -> np.ndarray:
    """Globally optimal 1-D k-means (minimum within-cluster sum of squares).

    Dynamic programming over the sorted values: D[m, j] is the least cost of splitting the first j
    values into m contiguous clusters (optimal 1-D clusters are contiguous in sorted order). Among
    equal-cost splits the one with the earliest split point wins, so the result is deterministic.

    Args:
      values: `(N,)` finite values with at least k distinct values.
    Returns:
      `(k,)` float64 centroids in increasing order.
    """
    x_N = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if not np.all(np.isfinite(x_N)):
        raise ValueError("k-means values contain NaN or inf")
    if k < 1 or np.unique(x_N).size < k:
        raise ValueError(
            f"k-means with k={k} needs at least {k} distinct values, got {np.unique(x_N).size}"
        )
    n = x_N.size
    centred_N = x_N - x_N.mean()  # centring keeps the prefix-sum variance formula well conditioned
    s1 = np.concatenate([[0.0], np.cumsum(centred_N)])
    s2 = np.concatenate([[0.0], np.cumsum(centred_N**2)])
    i_idx, j_idx = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    width = np.maximum(j_idx - i_idx, 1)
    # cost[i, j]: sum of squares of x[i:j] about its mean; +inf where the segment is empty.
    cost = s2[j_idx] - s2[i_idx] - (s1[j_idx] - s1[i_idx]) ** 2 / width
    cost = np.where(j_idx > i_idx, np.maximum(cost, 0.0), np.inf)
    best = cost[0].copy()  # one cluster over x[:j]
    split = np.zeros((k, n + 1), dtype=np.int64)
    for m in range(1, k):
        total = best[:, None] + cost  # last cluster x[i:j] after m clusters over x[:i]
        split[m] = np.argmin(total, axis=0)
        best = total[split[m], np.arange(n + 1)]
    bounds = [n]
    for m in range(k - 1, 0, -1):
        bounds.append(int(split[m, bounds[-1]]))
    bounds.append(0)
    bounds = bounds[::-1]
    return np.array([x_N[bounds[i] : bounds[i + 1]].mean() for i in range(k)])


def midpoints(centroids) -> np.ndarray:
    """`(k-1,)` class boundaries halfway between adjacent ordered centroids."""
    c_K = np.asarray(centroids, dtype=np.float64)
    return (c_K[:-1] + c_K[1:]) / 2.0


def classify(values, boundaries):
    """Class index = number of boundaries at or below the value (a value on a boundary goes up).

    Args:
      values: any shape, NumPy or JAX. boundaries: `(k-1,)` increasing.
    Returns:
      int32 classes of the same shape, in the array library of `values`.
    """
    # JAX is looked up, not imported: the dataset tools read ontologies without the JAX stack,
    # and a JAX array (or tracer) exists only once JAX is imported.
    jax = sys.modules.get("jax")
    if jax is not None and isinstance(values, jax.Array):
        import jax.numpy as xp
    else:
        xp = np
    v = xp.asarray(values)
    b = xp.asarray(boundaries, dtype=v.dtype if xp.issubdtype(v.dtype, xp.floating) else None)
    b_xK = b.reshape((1,) * v.ndim + (-1,))
    return (v[..., None] >= b_xK).sum(axis=-1).astype(xp.int32)


def quantile_edges(values, n_bins: int = N_STIFFNESS_BINS) -> np.ndarray:
    """`(n_bins-1,)` interior edges at the 1/n, ..., (n-1)/n quantiles (linear interpolation)."""
    v_N = np.asarray(values, dtype=np.float64).ravel()
    if n_bins < 2 or v_N.size < 2:
        raise ValueError(
            f"{n_bins} quantile bins need n_bins >= 2 and at least 2 values, got {v_N.size}"
        )
    if not np.all(np.isfinite(v_N)):
        raise ValueError("quantile values contain NaN or inf")
    return np.quantile(v_N, np.arange(1, n_bins) / n_bins)


@dataclasses.dataclass(frozen=True)
class Ontology:
    """Fixed class boundaries of a dataset (fitted once on all objects, never per split or seed)."""

    mass_centroids: tuple[float, ...]
    mass_boundaries: tuple[float, ...]
    friction_centroids: tuple[float, ...]
    friction_boundaries: tuple[float, ...]
    stiffness_edges: tuple[float, ...]
    n_objects: int

    def __post_init__(self):
        for name in ("mass", "friction"):
            c = getattr(self, f"{name}_centroids")
            b = getattr(self, f"{name}_boundaries")
            if len(c) != N_CLASSES or len(b) != N_CLASSES - 1:
                raise ValueError(
                    f"{name}: need {N_CLASSES} centroids and {N_CLASSES - 1} boundaries, "
                    f"got {c}, {b}"
                )
            if not all(c[i] < b[i] < c[i + 1] for i in range(len(b))):
                raise ValueError(f"{name}: boundaries {b} must lie strictly between centroids {c}")
        edges = self.stiffness_edges
        if len(edges) != N_STIFFNESS_BINS - 1 or any(a > b for a, b in pairwise(edges)):
            raise ValueError(
                f"stiffness_edges must be {N_STIFFNESS_BINS - 1} non-decreasing values, got {edges}"
            )
        if self.n_objects < 1:
            raise ValueError(f"n_objects={self.n_objects} must be positive")

    def mass_class(self, mass_g):
        return classify(mass_g, self.mass_boundaries)

    def friction_class(self, friction):
        return classify(friction, self.friction_boundaries)

    def stiffness_bin(self, stiffness_n_per_mm):
        return classify(stiffness_n_per_mm, self.stiffness_edges)

    def to_dict(self) -> dict[str, Any]:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Ontology:
        names = {f.name for f in dataclasses.fields(cls)}
        missing = names - set(data)
        if missing:
            raise ValueError(f"ontology is missing fields {sorted(missing)}")
        return cls(
            **{
                n: tuple(float(x) for x in data[n]) if n != "n_objects" else int(data[n])
                for n in names
            }
        )


def fit_ontology(mass_g, friction, stiffness_n_per_mm) -> Ontology:
    """Fit the ontology on every object's measured means (`(N_objects,)` each)."""
    mass_c = kmeans_1d(mass_g)
    friction_c = kmeans_1d(friction)
    edges = quantile_edges(stiffness_n_per_mm)
    n = np.asarray(mass_g).size
    if np.asarray(friction).size != n or np.asarray(stiffness_n_per_mm).size != n:
        raise ValueError("mass, friction and stiffness must have one value per object")
    return Ontology(
        mass_centroids=tuple(map(float, mass_c)),
        mass_boundaries=tuple(map(float, midpoints(mass_c))),
        friction_centroids=tuple(map(float, friction_c)),
        friction_boundaries=tuple(map(float, midpoints(friction_c))),
        stiffness_edges=tuple(map(float, edges)),
        n_objects=int(n),
    )
