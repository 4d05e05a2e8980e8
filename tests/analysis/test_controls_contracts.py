"""Contracts of the numbers `gmvh analyze` reports about the latent and its controls.

Each test states the contract it holds (README, docs/FORMAT.md, a module docstring). Most use
small arrays and monkeypatched training; the untrained-encoder test embeds the tiny run.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from analysis_helpers import TinyRun

from gmvh_core.analysis import controls, lomo
from gmvh_core.analysis.embed import Embedding, by_material_csv, latents_csv
from gmvh_core.analysis.known import Known
from gmvh_core.analysis.stats import spearman


def _emb(materials: list[str], splits: list[str], raw: np.ndarray, **kw: Any) -> Embedding:
    n = len(materials)
    keys = [f"{m}/c{i:02d}" for i, m in enumerate(materials)]
    return Embedding(keys, materials, splits, np.asarray(raw, np.float32), np.full(n, np.nan),
                     np.full(n, np.nan), **kw)  # fmt: skip


def _tiny_cfg(tmp_path: Path, **kw: Any):
    from gmvh_core.learn.config import make_config

    return make_config("tiny", data=str(tmp_path / "data"), tracks=str(tmp_path / "tracks"),
                       **kw)  # fmt: skip


# ---------------------------------------------------------------- leave one material out


def test_a_fold_scores_the_held_out_material_by_its_place_among_the_seen_ones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """lomo.py: the video estimates are scored as m's place among the *seen* materials of the
    same fold, "the fraction of seen materials whose mean predicted value (same model) lies
    below m's" (`size_rel`, `density_video_rel`); `size` is the held-out material's mean
    prediction, and each density column is its own force-law path's."""
    mats = ["a", "a", "b", "c", "x", "x"]
    raw = np.array([[1.0, 5.0], [1.2, 5.0], [2.0, 6.0], [3.0, 7.0], [2.5, 0.1], [2.7, 0.3]])
    emb = _emb(mats, ["train", "train", "train", "train", "unseen", "unseen"], raw)
    split = {"a": "seen", "b": "seen", "c": "seen", "x": "unseen"}
    cal = SimpleNamespace(normalize=lambda r: r, force_law=None, material_split=split)
    monkeypatch.setattr(lomo, "calibrate", lambda e, k, c: cal)
    monkeypatch.setattr(lomo, "predict", lambda c, prop, z: z[:, 0 if prop == "size" else 1])

    def fake_force_density(e: Any, c: Any, size: Any, z: Any = None, form: Any = None) -> Any:
        level = 2.0 if z is None else 3.0 if form == "tracks" else 1.0
        return np.full(len(e.materials), level)

    monkeypatch.setattr(lomo, "force_density", fake_force_density)

    def fake_flags(e: Any, c: Any, z: Any) -> Any:  # (video alone: without the force features)
        return np.array([0, 0, 0, 1, 1, 0 if e.force_feats is None else 1], dtype=bool)

    monkeypatch.setattr(lomo, "ood_flags", fake_flags)
    emb.force_feats = np.zeros((len(mats), 2))
    got = lomo._heldout_estimates(emb, Known(), "x", None)  # type: ignore[arg-type]
    assert (got["ood_rate_video"], got["ood_rate_force"]) == (0.5, 1.0)  # x's own clips' rates
    assert got["size"] == pytest.approx(2.6)  # x's own clips' mean
    assert got["size_rel"] == pytest.approx(2 / 3)  # a, b below; c above (x not among them)
    assert got["density_video"] == pytest.approx(0.2)
    assert got["density_video_rel"] == 0.0  # its density prediction is below every seen one's
    assert (got["density_force"], got["density_force_size"], got["density_force_tracks"]) == (
        1.0,
        2.0,
        3.0,
    )


def test_a_fold_trains_without_its_material_with_its_seed(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """lomo.py: "per material and seed, train without it": the fold's run holds out exactly
    the material it scores (every other material is seen) and trains with the fold's seed,
    clips and epochs."""
    from gmvh_core.learn import train

    trained: list[Any] = []
    monkeypatch.setattr(train, "train_run", lambda cfg, out, resume=False: trained.append(cfg))
    monkeypatch.setattr(lomo, "_fold_methods", lambda *a: {})
    cfg = _tiny_cfg(tmp_path, unseen=["grit", "pea"], seed=0, epochs=2)
    run = SimpleNamespace(path=tmp_path / "run", cfg=cfg)
    res = lomo.lomo_one(run, "fine", 7, 3, 4, Known(), lomo.CalibrationConfig())
    assert len(trained) == 1
    fold = trained[0]
    assert fold.unseen == ["fine"] and fold.seed == 7
    assert fold.epochs == 3 and fold.max_clips_per_material == 4
    assert res["material"] == "fine" and res["seed"] == 7


def test_every_fold_method_scores_its_own_latents_with_the_folds_seed(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """lomo.py: a fold estimates the held-out material "for the model and the controls";
    analyze.seed_values: the seeded controls (untrained, chance, first frame) take the fold's
    seed, and the first-frame control is trained without the held-out material too."""
    from gmvh_core.learn import run as learn_run

    fold_emb = _emb(["a", "b"], ["train", "train"], np.zeros((2, 4)))
    drawn: dict[str, Any] = {}

    def control(name: str, value: float):
        def make(*args: Any) -> np.ndarray:
            drawn[name] = args[-1] if name in ("untrained", "chance") else None
            return np.full((2, 4), value, np.float32)

        return make

    monkeypatch.setattr(learn_run, "load_run", lambda p: p)
    monkeypatch.setattr(lomo, "embed_run", lambda r, keep_x=False: fold_emb)
    for name, (label, value) in {"tracks_pca": ("pca", 1.0), "visibility_pca": ("vis", 2.0),
                                 "first_step_pca": ("step", 3.0),
                                 "untrained_encoder": ("untrained", 4.0),
                                 "chance": ("chance", 5.0)}.items():  # fmt: skip
        monkeypatch.setattr(lomo.controls, name, control(label, value))

    def ff_run(run: Any, out: Path, seed: int, **changes: Any) -> Path:
        drawn["first_frame"] = (seed, changes.get("unseen"))
        return out

    monkeypatch.setattr(lomo.controls, "first_frame_run", ff_run)

    def estimates(e: Embedding, known: Known, m: str, cfg: Any) -> dict[str, float]:
        return {"latent": float(np.asarray(e.raw).mean())}

    monkeypatch.setattr(lomo, "_heldout_estimates", estimates)
    cfg = _tiny_cfg(tmp_path, seed=0)
    run = SimpleNamespace(path=tmp_path / "run", cfg=cfg)
    changes = {"unseen": ["x"], "seed": 7, "epochs": 1, "max_clips_per_material": 4,
               "patience": 1}  # fmt: skip
    methods = lomo._fold_methods(run, tmp_path / "fold", "x", 7, changes, Known(), None)  # type: ignore[arg-type]
    assert {m: v["latent"] for m, v in methods.items() if m != "first_frame"} == {
        "trained": 0.0,
        "pca_tracks": 1.0,
        "visibility_pca": 2.0,
        "first_step_pca": 3.0,
        "untrained": 4.0,
        "chance": 5.0,
    }
    assert drawn["untrained"] == 7 and drawn["chance"] == 7
    assert drawn["first_frame"] == (7, ["x"])


def test_lomo_seeds_are_the_runs_seed_and_the_next(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """docs/FORMAT.md `seed_values`: every seeded method uses the run's seed and the next
    ones, "as leave one material out's"; every material is held out once per seed."""
    import gmvh_core.recording as recording

    mats = ["a", "b", "c", "d"]
    monkeypatch.setattr(recording, "load_dataset", lambda d: SimpleNamespace(materials=mats))
    calls: list[tuple[str, int]] = []

    def one(run: Any, m: str, s: int, *rest: Any) -> int:
        calls.append((m, s))
        return s

    monkeypatch.setattr(lomo, "lomo_one", one)
    monkeypatch.setattr(lomo, "aggregate", lambda results, known, materials: results)
    run = SimpleNamespace(cfg=SimpleNamespace(seed=5, data="d"))
    lomo.run_lomo(run, Known(), 2, 1, 4, lomo.CalibrationConfig())
    assert sorted(calls) == sorted((m, s) for m in mats for s in (5, 6))


def test_each_trained_seed_and_first_frame_seed_is_scored_on_its_own_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """analyze.py: `trained` is "the run, plus retrained seeds under RUN/seeds/" and
    `first_frame` an IF model per seed under RUN/controls/first_frame/: seed k's score is
    that seed's run's, not the analyzed run's again."""
    from gmvh_core.analysis import analyze as A
    from gmvh_core.learn import run as learn_run

    emb = SimpleNamespace(raw=np.zeros((6, 4)), with_raw=lambda z: ("control", z))
    monkeypatch.setattr(A, "score_latents", lambda e, known, cal: e)
    monkeypatch.setattr(A, "embed_run", lambda r: ("embedded", r))
    monkeypatch.setattr(learn_run, "load_run", lambda p: p)
    monkeypatch.setattr(A, "seed_run", lambda run, s, e: f"seeds/s{s}")
    monkeypatch.setattr(A, "first_frame_seed", lambda run, s, c: f"ff/s{s}")
    for name in ("tracks_pca", "visibility_pca", "first_step_pca"):
        monkeypatch.setattr(A.controls, name, lambda e, d: "pca")
    monkeypatch.setattr(A.controls, "untrained_encoder", lambda e, c, s: ("u", s))
    monkeypatch.setattr(A.controls, "chance", lambda e, d, s: ("d", s))
    run = SimpleNamespace(cfg=SimpleNamespace(seed=5))
    out = A.method_scores(run, emb, None, A.AnalyzeConfig(seeds=3))  # type: ignore[arg-type]
    assert out["trained"] == [emb, ("embedded", "seeds/s6"), ("embedded", "seeds/s7")]
    assert out["first_frame"] == [("embedded", f"ff/s{s}") for s in (5, 6, 7)]
    assert out["untrained"] == [("control", ("u", s)) for s in (5, 6, 7)]
    assert out["chance"] == [("control", ("d", s)) for s in (5, 6, 7)]


def _fold(material: str, seed: int, size_rel: float, dens_rel: float) -> dict[str, Any]:
    props = {p: math.nan for p in ("density_force", "density_force_size",
                                   "density_force_tracks", "density_force_auto")}  # fmt: skip
    meth = {"size_rel": size_rel, "density_video_rel": dens_rel, **props}
    return {"material": material, "seed": seed, "epochs": 1, "clips_per_material": 4,
            "methods": {"trained": meth}}  # fmt: skip


def test_lomo_rhos_are_per_seed_against_each_propertys_truth_with_population_sd() -> None:
    """lomo.aggregate: method -> property -> {per_seed rhos, mean, std} over the held-out
    materials: `size_rel` ranked against the true size, `density_video_rel` against the true
    density, each seed's folds apart; README: "± is the population sd over seeds (ddof 0)"."""
    size = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0, "e": 5.0}
    dens = {"a": 500.0, "b": 2000.0, "c": 1000.0, "d": 1500.0, "e": 3000.0}
    known = Known(size_mm=size, density_kg_m3=dens)
    mats = list(size)
    seed0_size = [0.0, 0.25, 0.5, 0.75, 1.0]  # in size order: rho 1
    seed1_size = [0.25, 0.0, 0.75, 1.0, 0.5]
    seed0_dens = [0.0, 0.75, 0.25, 0.5, 1.0]  # in density order: rho 1
    seed1_dens = [0.25, 0.5, 0.0, 1.0, 0.75]
    results = [_fold(m, 0, seed0_size[i], seed0_dens[i]) for i, m in enumerate(mats)]
    results += [_fold(m, 1, seed1_size[i], seed1_dens[i]) for i, m in enumerate(mats)]
    out = lomo.aggregate(results, known, mats)
    assert out["seeds"] == [0, 1]
    for prop, truth, vals in (("size_rel", size, (seed0_size, seed1_size)),
                              ("density_video_rel", dens, (seed0_dens, seed1_dens))):  # fmt: skip
        want = [spearman(np.array(v), np.array([truth[m] for m in mats])) for v in vals]
        cell = out["methods"]["trained"][prop]
        assert want[0] == pytest.approx(1.0) and want[1] < 0.9
        assert cell["per_seed"] == pytest.approx(want)
        assert cell["mean"] == pytest.approx(np.mean(want))
        assert cell["std"] == pytest.approx(np.std(want, ddof=0))


def test_the_summary_is_mean_population_sd_and_count_over_finite_seeds() -> None:
    """docs/FORMAT.md: `summary` is method -> metric -> `[mean, population sd, n]` over seeds
    (analyze.summarize: NaN values left out, and not counted in n)."""
    from gmvh_core.analysis.analyze import METRICS, summarize

    runs = [{m: v for m in METRICS} for v in (0.5, 1.0, 0.9, math.nan)]
    out = summarize({"trained": runs})["trained"]
    vals = [0.5, 1.0, 0.9]
    for m in METRICS:
        assert out[m][0] == pytest.approx(np.mean(vals))
        assert out[m][1] == pytest.approx(np.std(vals, ddof=0))
        assert out[m][2] == 3


def test_properties_md_shows_the_sd_it_is_given() -> None:
    """properties.md (report.py): a cell is "mean ± sd (n)" with the population sd of the
    summary as stored, not another; the LOMO table reads each property's mean ± sd under its
    own heading and names the seeds it is over."""
    from gmvh_core.analysis.report import LOMO_PROPS, _lomo_table, _ms

    assert _ms([0.5, 0.1, 3]) == "0.500 ± 0.100 (n=3)"
    props = {p: {"mean": 0.1 * (k + 1), "std": 0.01 * (k + 1)} for k, p in enumerate(LOMO_PROPS)}
    lines = _lomo_table({"materials": ["a", "b", "c", "d"], "seeds": [3, 4],
                         "methods": {"trained": props}})  # fmt: skip
    assert "seeds [3, 4]" in lines[0]
    cells = [c.strip() for c in lines[-1].strip("|").split("|")][1:]
    want = [f"{0.1 * (k + 1):.3f} ± {0.01 * (k + 1):.3f}" for k in range(len(LOMO_PROPS))]
    assert cells == [*want, "n/a"]  # (folds scored before the OOD flag rates: no such column)


def test_lomo_scores_the_size_order_again_without_the_materials_the_trained_model_flags() -> None:
    """lomo.aggregate: a held-out material whose fold's trained model flags most of its clips
    out of distribution from video alone (over FLAGGED_SHARE) is left out of
    `size_rel_unflagged` for that seed alone, for every method; `size_rel` keeps it."""
    from gmvh_core.analysis.report import _lomo_table

    size = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0, "e": 5.0}
    known = Known(size_mm=size, density_kg_m3={m: 1000.0 + v for m, v in size.items()})
    mats = list(size)
    places = [0.0, 1.0, 0.25, 0.5, 0.75]  # b placed as the largest: rho 0.4
    results = []
    for seed, rate_b in ((0, 0.75), (1, 0.5)):  # flagged on 3 of 4 clips, then on 2 of 4
        for m, place in zip(mats, places, strict=True):
            fold = _fold(m, seed, place, place)
            fold["methods"]["trained"]["ood_rate_video"] = rate_b if m == "b" else 0.0
            fold["methods"]["chance"] = {"size_rel": place}  # (a control: scored alike)
            results.append(fold)
    out = lomo.aggregate(results, known, mats)
    assert out["flagged_video"] == {"0": ["b"], "1": []}
    assert out["ood_rate_video"] == pytest.approx({"a": 0.0, "b": 0.625, "c": 0.0, "d": 0.0,
                                                   "e": 0.0})  # fmt: skip
    rho_all = spearman(np.array(places), np.array([size[m] for m in mats]))
    assert rho_all == pytest.approx(0.4)
    for meth in ("trained", "chance"):
        cell = out["methods"][meth]["size_rel_unflagged"]
        assert cell["per_seed"] == pytest.approx([1.0, rho_all])  # without b: in order
        assert out["methods"][meth]["size_rel"]["per_seed"] == pytest.approx([rho_all, rho_all])
    text = "\n".join(_lomo_table(out))
    assert "b 0.625, a 0.000" in text and "(flagged, by seed: seed 0: b; seed 1: none)" in text


# ---------------------------------------------------------------- the controls


def _tracks(n: int = 24, seed: int = 0) -> np.ndarray:
    """Featurized tracks [n, C=3, T=4, R=3, N=5]: x, y, then the alive mask."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3, 4, 3, 5)).astype(np.float32)
    x[:, -1] = (rng.random((n, 4, 3, 5)) < 0.8).astype(np.float32)
    return x


@pytest.mark.parametrize("name", ["tracks_pca", "visibility_pca", "first_step_pca"])
def test_a_pca_control_is_fit_on_the_seen_train_clips_alone(name: str) -> None:
    """controls.tracks_pca: the PCA is "fit on the same seen-train clips" as the tracks basis
    (trackpca.py: "fit on its seen-train clips"); (a') and (c') are PCAs of the same kind:
    what the held-out and unseen clips hold changes their own projections, never the axes."""
    x = _tracks()
    splits = ["train"] * 12 + ["val"] * 4 + ["test"] * 4 + ["unseen"] * 4
    emb = _emb(["m"] * 24, splits, np.zeros((24, 3)), x=x)
    other = x.copy()
    other[12:] = _tracks(seed=9)[12:]  # other held-out and unseen clips, the same train clips
    fn = getattr(controls, name)
    z = fn(emb, 3)
    z2 = fn(_emb(["m"] * 24, splits, np.zeros((24, 3)), x=other), 3)
    np.testing.assert_allclose(z[:12], z2[:12], atol=1e-5)
    assert not np.allclose(z[12:], z2[12:])


def test_the_first_step_control_reads_the_first_step_alone() -> None:
    """controls.first_step_pca (c'): "each point's move from the first tracked frame to the
    next, and which points are alive then": what happens after the second step is not read."""
    x = _tracks()
    x[:, -1] = 1.0
    splits = ["train"] * 16 + ["unseen"] * 8
    z = controls.first_step_pca(_emb(["m"] * 24, splits, np.zeros((24, 3)), x=x), 3)
    later = x.copy()
    later[:, :, 2:] = _tracks(seed=4)[:, :, 2:]  # other steps 2, 3 (positions and mask)
    z2 = controls.first_step_pca(_emb(["m"] * 24, splits, np.zeros((24, 3)), x=later), 3)
    np.testing.assert_allclose(z, z2, atol=1e-5)
    lost = x.copy()
    lost[:, :, 1, 0, 0] = 0.0  # a point lost at the second step (its entries 0 there)
    moved = lost.copy()
    moved[:, :-1, 0, 0, 0] += np.linspace(1, 3, 24)[:, None]  # wherever it was at first
    z3 = controls.first_step_pca(_emb(["m"] * 24, splits, np.zeros((24, 3)), x=lost), 3)
    z4 = controls.first_step_pca(_emb(["m"] * 24, splits, np.zeros((24, 3)), x=moved), 3)
    np.testing.assert_allclose(z3, z4, atol=1e-5)


def test_chance_latents_are_drawn_from_the_seed() -> None:
    """controls.chance (d): random latents, one draw per seed (analyze.seed_values: runs that
    differed only in --seed had the very same chance latents): each seed its own, the same
    seed the same."""
    emb = _emb(["a"] * 10, ["train"] * 10, np.zeros((10, 4)))
    z0, z1 = controls.chance(emb, 4, 0), controls.chance(emb, 4, 1)
    assert z0.shape == (10, 4)
    assert not np.allclose(z0, z1)
    np.testing.assert_array_equal(z0, controls.chance(emb, 4, 0))


def test_the_untrained_control_is_a_fresh_encoder_of_its_seed(tiny_run: TinyRun) -> None:
    """controls.untrained_encoder (b): "the run's encoder architecture with fresh weights from
    `seed`, no training": not the trained latents, and another seed gives other weights."""
    import torch

    from gmvh_core.analysis.embed import embed_run
    from gmvh_core.learn.config import TrainConfig
    from gmvh_core.learn.run import build_model, load_run

    run = load_run(tiny_run.run)
    emb = embed_run(run, keep_x=True)
    assert emb.x is not None
    u0 = controls.untrained_encoder(emb, run.cfg, 0)
    u1 = controls.untrained_encoder(emb, run.cfg, 1)
    assert u0.shape == emb.raw.shape
    assert not np.allclose(u0, u1) and not np.allclose(u0, emb.raw)
    fresh = build_model(TrainConfig(**{**run.cfg.to_json(), "seed": 1})).eval()
    with torch.no_grad():
        want = fresh.encode(torch.from_numpy(np.ascontiguousarray(emb.x))).numpy()  # type: ignore[operator]
    np.testing.assert_allclose(u1, want, rtol=1e-4, atol=1e-5)


def test_the_first_frame_control_is_an_if_model_of_the_runs_recipe_and_seed(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """controls.first_frame_run (c): "the paper's IF model (the phase's first frame -> force,
    same encoder-decoder family, latent size, ... and seed as `run`, with `changes`)": it
    sees one frame, never the tracks, and takes the seed it is given."""
    from gmvh_core.learn import train

    trained: list[Any] = []
    monkeypatch.setattr(train, "train_run", lambda cfg, out, resume=False: trained.append(cfg))
    cfg = _tiny_cfg(tmp_path, seed=0, epochs=2, unseen=["grit"])
    run = SimpleNamespace(path=tmp_path / "run", cfg=cfg)
    out = tmp_path / "ff"
    controls.first_frame_run(run, out, 3, epochs=1, unseen=["x"])
    (ff,) = trained
    assert ff.model == "if" and ff.seed == 3 and ff.epochs == 1 and ff.unseen == ["x"]
    assert ff.latent_dim == cfg.latent_dim and ff.n_classes == 0


# ---------------------------------------------------------------- latents.csv


def test_latents_csv_keeps_each_clips_split_and_by_material_its_own_means() -> None:
    """docs/FORMAT.md: latents.csv is one row per clip, `clip,material,split,z0,...`;
    latents_by_material.csv is `material,kind,n_clips,z0,...` (kind: seen, unseen or
    external), the mean of that material's clips."""
    mats = ["a", "a", "a", "b", "b", "u", "e"]
    splits = ["train", "val", "test", "train", "test", "unseen", "external"]
    z = np.arange(14, dtype=float).reshape(7, 2)
    emb = _emb(mats, splits, z)
    rows = list(csv.reader(io.StringIO(latents_csv(emb, z))))
    assert rows[0] == ["clip", "material", "split", "z0", "z1"]
    assert [r[1:3] for r in rows[1:]] == [list(p) for p in zip(mats, splits, strict=True)]
    np.testing.assert_allclose([[float(v) for v in r[3:]] for r in rows[1:]], z)
    cal = SimpleNamespace(material_split={"a": "seen", "b": "seen", "u": "unseen"})
    by = list(csv.reader(io.StringIO(by_material_csv(emb, z, cal))))  # type: ignore[arg-type]
    assert by[0] == ["material", "kind", "n_clips", "z0", "z1"]
    got = {r[0]: (r[1], int(r[2]), [float(v) for v in r[3:]]) for r in by[1:]}
    assert got == {
        "a": ("seen", 3, [2.0, 3.0]),
        "b": ("seen", 2, [7.0, 8.0]),
        "e": ("external", 1, [12.0, 13.0]),
        "u": ("unseen", 1, [10.0, 11.0]),
    }


def test_the_tracks_basis_is_fit_on_the_seen_train_clips_alone(tiny_run: TinyRun) -> None:
    """embed.embed_keys: with `refit_basis` "the basis is fit again on the clips of split
    "train""; fit_track_basis: "`latent_dim` components of its seen-train clips' inputs".
    The tracks PCA control (a) and the force law's tracks form read this basis: a fit that
    took in held-out or unseen clips would let them shape the control's axes."""
    from gmvh_core.analysis.embed import embed_run, fit_track_basis
    from gmvh_core.analysis.trackpca import TrackBasis
    from gmvh_core.learn.run import load_run

    run = load_run(tiny_run.run)
    emb = embed_run(run, keep_x=True, refit_basis=True)
    assert emb.x is not None and emb.new_basis is not None
    train = np.asarray(emb.splits) == "train"
    assert 2 <= train.sum() < len(train)
    want = TrackBasis.fit(emb.x[train], run.cfg.latent_dim)
    for got in (emb.new_basis, fit_track_basis(run, save=False)):
        np.testing.assert_allclose(got.mean, want.mean, atol=1e-6)
        np.testing.assert_allclose(np.abs(got.comps), np.abs(want.comps), atol=1e-5)
