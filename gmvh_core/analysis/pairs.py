"""Rank every pair of latent dimensions by how well it orders known size and density.

Projection (stated once, used everywhere): for a pair (i, j) take the per-material mean latents
of the materials whose value is known, m_k in R^2. The direction u in the pair's plane is the
least-squares fit of the ranks of the known values on the centred means (u = argmin
sum_k (r_k - mean(r) - u . (m_k - mean(m)))^2). The pair's score for that property is the
Spearman correlation between u . m_k and the known values. Size and density get their own
directions; the combined score is the mean of the two (or the one that is known).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import stats

from gmvh_core.analysis.stats import DENSITY_CLASSES, SIZE_CLASSES, material_means, spearman
from gmvh_core.errors import GmvhError


@dataclass
class PairScore:
    """How well latent dims (i, j) order the known materials."""

    i: int  # first latent dimension
    j: int  # second latent dimension (j > i)
    size_rho: float  # Spearman of the size projection with known size (NaN: unknown)
    density_rho: float  # Spearman of the density projection with known density (NaN: unknown)
    score: float  # mean of the known rhos (NaN when none)
    size_dir: list[float]  # unit direction in the (i, j) plane that sorts size
    density_dir: list[float]  # unit direction in the (i, j) plane that sorts density

    def to_json(self) -> dict[str, Any]:
        """JSON form; an undefined rho (NaN) is left out rather than written as NaN."""
        d = asdict(self)
        return {k: v for k, v in d.items() if not (isinstance(v, float) and math.isnan(v))}


def class_values(marks: dict[str, str], kind: str) -> dict[str, float]:
    """Class marks (material -> 'small'|'medium'|'large' or 'light'|...) as ordinals 0, 1, 2."""
    order = SIZE_CLASSES if kind == "size" else DENSITY_CLASSES
    out = {}
    for name, cls in marks.items():
        if cls not in order:
            raise GmvhError(None, f"{kind} class {cls!r} of {name!r} is not one of {order}")
        out[name] = float(order.index(cls))
    return out


def _direction(means: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Least-squares direction of the value ranks on the centred 2-D means: unit [2]."""
    ranks = stats.rankdata(values)
    mc = means - means.mean(axis=0)
    u, *_ = np.linalg.lstsq(mc, ranks - ranks.mean(), rcond=None)
    norm = float(np.linalg.norm(u))
    return u / norm if norm > 0 else np.array([1.0, 0.0])


def _score_one(
    means: np.ndarray, names: list[str], known: dict[str, float]
) -> tuple[float, np.ndarray]:
    idx = [k for k, n in enumerate(names) if n in known]
    if len(idx) < 3:
        return math.nan, np.zeros(2)
    vals = np.array([known[names[k]] for k in idx])
    if np.ptp(vals) == 0:
        return math.nan, np.zeros(2)
    u = _direction(means[idx], vals)
    return spearman(means[idx] @ u, vals), u


def check_known(known: dict[str, float], materials: list[str], what: str) -> None:
    unknown = sorted(set(known) - set(materials))
    if unknown:
        raise GmvhError(
            None, f"{what}: unknown material(s) {', '.join(unknown)} (not in the latents)"
        )


def rank_axis_pairs(
    latents: np.ndarray,
    materials: list[str],
    size_by_material: dict[str, float],
    density_by_material: dict[str, float],
) -> list[PairScore]:
    """All pairs i < j of latent dims [K, l], best combined score first."""
    latents = np.asarray(latents, dtype=float)
    if latents.ndim != 2 or latents.shape[1] < 2:
        raise GmvhError(None, f"latents must be [clips, l >= 2], got shape {latents.shape}")
    if len(materials) != len(latents):
        raise GmvhError(None, f"{len(materials)} material names for {len(latents)} latents")
    check_known(size_by_material, materials, "size marks")
    check_known(density_by_material, materials, "density marks")
    names, means = material_means(latents, materials)
    if len(names) < 3:
        raise GmvhError(None, f"need at least 3 materials to rank axis pairs, got {len(names)}")
    out = []
    for i, j in itertools.combinations(range(latents.shape[1]), 2):
        m2 = means[:, [i, j]]
        s_rho, s_dir = _score_one(m2, names, size_by_material)
        d_rho, d_dir = _score_one(m2, names, density_by_material)
        known = [r for r in (s_rho, d_rho) if not math.isnan(r)]
        score = float(np.mean(known)) if known else math.nan
        out.append(PairScore(i, j, s_rho, d_rho, score, s_dir.tolist(), d_dir.tolist()))
    out.sort(key=lambda p: (-p.score if not math.isnan(p.score) else math.inf, p.i, p.j))
    return out


def choose_pair(ranking: list[PairScore], override: tuple[int, int] | None, dim: int) -> PairScore:
    """The best pair, or the user's `--pair I,J` (checked against the latent size `dim`)."""
    if override is None:
        return ranking[0]
    i, j = sorted(override)
    if i == j or i < 0 or j >= dim:
        raise GmvhError(
            None, f"--pair {override[0]},{override[1]} is not a pair of dims in 0..{dim - 1}"
        )
    return next(p for p in ranking if (p.i, p.j) == (i, j))


def parse_pair(text: str) -> tuple[int, int]:
    """Parse `I,J`."""
    try:
        i, j = (int(v) for v in text.split(","))
    except ValueError:
        raise GmvhError(None, f"--pair must be I,J (two integers), not {text!r}") from None
    return i, j


def format_ranking(ranking: list[PairScore], chosen: PairScore) -> str:
    """A plain-text table of the ranking; the chosen pair marked with '*'."""

    def f(v: float) -> str:
        return "   -  " if math.isnan(v) else f"{v:+.3f}"

    lines = ["pair   size_rho  density_rho  score"]
    for p in ranking:
        mark = "*" if (p.i, p.j) == (chosen.i, chosen.j) else " "
        lines.append(f"{mark}z{p.i},z{p.j}  {f(p.size_rho)}    {f(p.density_rho)}     {f(p.score)}")
    return "\n".join(lines)
