"""Rank every pair of latent dimensions by how well it orders known size and density.

Projection (stated once, used everywhere): for a pair (i, j) take the per-material mean latents
of the materials whose value is known, m_k in R^2. The direction u in the pair's plane is the
least-squares fit of the ranks of the known values on the centred means (u = argmin
sum_k (r_k - mean(r) - u . (m_k - mean(m)))^2). The pair's score for that property is the
Spearman correlation between u . m_k and the known values (`size_rho`, `density_rho`). With
few materials a free direction sorts almost anything, so the ranking uses the leave-one-
material-out version: each material's rank is predicted by the fit on the others, and
`size_loo`/`density_loo` are the Spearman of those predictions with the known values. The
combined `score` is the mean of the known LOO rhos (ties broken by the in-sample rhos).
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
    size_loo: float  # leave-one-material-out Spearman for size (NaN: unknown)
    density_loo: float  # leave-one-material-out Spearman for density (NaN: unknown)
    score: float  # mean of the known LOO rhos (NaN when none)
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


def _rank_fit(means: np.ndarray, ranks: np.ndarray) -> np.ndarray:
    """Least-squares coefficients of the ranks on the centred 2-D means: [2]."""
    mc = means - means.mean(axis=0)
    u, *_ = np.linalg.lstsq(mc, ranks - ranks.mean(), rcond=None)
    return np.asarray(u)


def _direction(means: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Unit direction of `_rank_fit` of the value ranks: [2]."""
    u = _rank_fit(means, stats.rankdata(values))
    norm = float(np.linalg.norm(u))
    return u / norm if norm > 0 else np.array([1.0, 0.0])


def _loo_rho(means: np.ndarray, values: np.ndarray) -> float:
    """Spearman of each material's rank predicted by the rank fit on the other materials.

    The ranks are those among the other materials: ranks among all would hand each fold the
    held-out material's rank through the others' mean (it falls as the held-out rank rises),
    pulling every prediction towards anti-correlation."""
    pred = np.empty(len(values))
    for k in range(len(values)):
        rest = np.arange(len(values)) != k
        ranks = stats.rankdata(values[rest])
        u = _rank_fit(means[rest], ranks)
        pred[k] = ranks.mean() + (means[k] - means[rest].mean(axis=0)) @ u
    return spearman(pred, values)


def _score_one(
    means: np.ndarray, names: list[str], known: dict[str, float]
) -> tuple[float, float, np.ndarray]:
    """(in-sample rho, leave-one-out rho, unit direction) of one property in one pair."""
    idx = [k for k, n in enumerate(names) if n in known]
    if len(idx) < 3:
        return math.nan, math.nan, np.zeros(2)
    vals = np.array([known[names[k]] for k in idx])
    if np.ptp(vals) == 0:
        return math.nan, math.nan, np.zeros(2)
    u = _direction(means[idx], vals)
    return spearman(means[idx] @ u, vals), _loo_rho(means[idx], vals), u


FEW_RANKED = 4  # materials with a value: at most this many, the ranking's ties are said


def unranked_notes(
    materials: list[str],
    size_by_material: dict[str, float],
    density_by_material: dict[str, float],
    pair: tuple[int, int] | None = None,
) -> list[str]:
    """Why a property's columns of the ranking are empty: it needs at least 3 of the ranked
    materials with a value, and not all of one value (`_score_one`). One line per such
    property, and a last one on the pair shown (`pair`: the user's --pair) when none ranks."""
    names = set(materials)
    notes, unranked = [], 0
    for what, known in (("size", size_by_material), ("density", density_by_material)):
        vals = [v for m, v in known.items() if m in names]
        if len(vals) < 3:
            unranked += 1
            notes.append(
                f"{what}: {len(vals)} of the {len(names)} ranked materials have a {what} "
                f"(at least 3 are needed), so no pair is ranked by {what}"
            )
        elif np.ptp(vals) == 0:
            unranked += 1
            notes.append(f"{what}: every ranked material has the same {what} (class or value), "
                         f"so no pair is ranked by {what}")  # fmt: skip
        elif len(vals) <= FEW_RANKED:
            notes.append(f"{what}: only {len(vals)} ranked materials have a {what}: a rank "
                         "correlation over so few takes few values (over 3: -1, -0.5, 0.5, 1), "
                         "so many pairs tie and the best says little")  # fmt: skip
    if unranked == 2:
        shown = ("the first pair is shown (give --pair I,J)" if pair is None
                 else f"the pair --pair {pair[0]},{pair[1]} is shown")  # fmt: skip
        notes.append(f"no property ranks the pairs: {shown}")
    return notes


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
    # (fewer than 3 materials: every score NaN, as for too few marks; unranked_notes says why)
    names, means = material_means(latents, materials)
    out = []
    for i, j in itertools.combinations(range(latents.shape[1]), 2):
        m2 = means[:, [i, j]]
        s_rho, s_loo, s_dir = _score_one(m2, names, size_by_material)
        d_rho, d_loo, d_dir = _score_one(m2, names, density_by_material)
        score = _nanmean([s_loo, d_loo])
        out.append(
            PairScore(i, j, s_rho, d_rho, s_loo, d_loo, score, s_dir.tolist(), d_dir.tolist())
        )
    out.sort(key=_sort_key)
    return out


def _nanmean(vals: list[float]) -> float:
    known = [v for v in vals if not math.isnan(v)]
    return float(np.mean(known)) if known else math.nan


def _sort_key(p: PairScore) -> tuple[float, float, int, int]:
    def neg(v: float) -> float:
        return -v if not math.isnan(v) else math.inf

    return neg(p.score), neg(_nanmean([p.size_rho, p.density_rho])), p.i, p.j


def choose_pair(ranking: list[PairScore], override: tuple[int, int] | None, dim: int) -> PairScore:
    """The best pair, or the user's `--pair I,J` (checked against the latent size `dim`)."""
    if override is None:
        return ranking[0]
    i, j = check_pair(override, dim)
    return next(p for p in ranking if (p.i, p.j) == (i, j))


def check_pair(pair: tuple[int, int], dim: int) -> tuple[int, int]:
    """The user's `--pair I,J` as (low, high), or a GmvhError if it is not two dims of 0..dim-1."""
    i, j = sorted(pair)
    if i == j or i < 0 or j >= dim:
        raise GmvhError(None, f"--pair {pair[0]},{pair[1]} is not a pair of dims in 0..{dim - 1}")
    return i, j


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

    lines = ["pair   size_rho  size_loo  dens_rho  dens_loo  score"]
    for p in ranking:
        mark = "*" if (p.i, p.j) == (chosen.i, chosen.j) else " "
        vals = (p.size_rho, p.size_loo, p.density_rho, p.density_loo, p.score)
        lines.append(f"{mark}z{p.i},z{p.j}  " + "    ".join(f(v) for v in vals))
    return "\n".join(lines)
