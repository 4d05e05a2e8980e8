"""`gmvh embed`: the normalized latent of every clip, per-material means, calibration, pairs.

Latents are z-scored with the mean and std of the run's seen-train clips (stored in
`RUN/calibration.json`), so latents of another data set embedded with the same model are on
the same scale.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.analysis.calibrate import (
    CALIBRATION_NAME,
    MAX_LATENT,
    Calibration,
    CalibrationConfig,
    ClipForces,
    build_calibration,
    check_latent_spread,
)
from gmvh_core.analysis.known import Known, apply_marks, from_dataset
from gmvh_core.analysis.motion import clip_motion_features
from gmvh_core.analysis.pairs import (
    PairScore,
    check_pair,
    choose_pair,
    rank_axis_pairs,
    unranked_notes,
)
from gmvh_core.analysis.stats import SEEN_SPLITS
from gmvh_core.analysis.trackpca import BASIS_NAME, TrackBasis
from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    atomic_group,
    atomic_write_json,
    atomic_write_text,
    check_not_inside_outputs,
    check_out_file,
    check_replaces_own,
    check_writes_into,
    decimal,
    read_json,
)
from gmvh_core.learn.data import dataset_beds
from gmvh_core.provenance import provenance
from gmvh_core.recording import DATASET_NAME, Dataset, load_dataset

log = logging.getLogger(__name__)
LATENTS_NAME, BY_MATERIAL_NAME, PAIRS_NAME = (
    "latents.csv",
    "latents_by_material.csv",
    "axis_pairs.json",
)


@dataclass
class Embedding:
    """Latents of a list of clips. K clips, l latent dims."""

    keys: list[str]  # clip keys material/clip [K]
    materials: list[str]  # [K]
    splits: list[str]  # train | val | test | unseen | external [K]
    raw: np.ndarray  # float32 [K, l] encoder output
    force_n: np.ndarray  # [K] mean phase force (N); NaN where not known
    depth_m: np.ndarray  # [K] probe depth (m); NaN where not known
    x: np.ndarray | None = None  # [K, C, T, R, N] model inputs, kept only when asked for
    alive: np.ndarray | None = None  # [K] fraction of track entries alive (mask channel)
    force_feats: np.ndarray | None = None  # [K, 2] ood.force_features (NaN rows: no force)
    motion_feats: np.ndarray | None = None  # [K, F] motion.motion_features (points runs only)
    track_pcs: np.ndarray | None = None  # [K, P] tracks' principal components (trackpca.py;
    # points runs only), for the force law's tracks form
    appearance_feats: np.ndarray | None = None  # [K, A] appearance.track_appearance (points runs)
    beds: list[str] | None = None  # [K] settled bed of each clip (learn/data.beds_of over its
    # material's clips; the clip's own key where not known)
    new_basis: TrackBasis | None = None  # a tracks basis fit here (refit_basis): saved with
    # the calibration by save_calibration, so that a failed calibration leaves the run as it was

    def with_raw(self, raw: np.ndarray) -> Embedding:
        """The same clips with other latents (a control's)."""
        return replace(self, raw=np.asarray(raw, dtype=np.float32), x=None)


def embed_keys(
    run,
    keys: list[str],
    splits: list[str],
    data=None,
    tracks=None,
    keep_x: bool = False,
    basis: TrackBasis | None = None,
    refit_basis: bool = False,
) -> Embedding:
    """Encode clips `keys` with a TrainedRun (its own data set unless `data` is given).

    Points runs also project the tracks on `basis`; without one, on the run's saved basis
    (RUN/track_basis.npz). With `refit_basis` (what calibrates the run: `gmvh embed`), the
    basis is fit again on the clips of split "train" of the run's own data set and saved
    (fit_track_basis) by save_calibration with the calibration.json it belongs with; other
    readers (analyze, evaluate) never replace it under that calibration."""
    if not keys:
        raise GmvhError(data or run.path, "no clips to embed")
    ex = run.examples(keys, data, tracks)
    force_raw = ex.force if ex.force.size else None
    raw = run.encode(ex.x, force_raw if run.cfg.model == "classifier" else None)
    bad = np.flatnonzero(~np.isfinite(raw).all(axis=1))
    if len(bad):  # (a diverged model; calibration and pair ranking would fail obscurely)
        raise GmvhError(run.path, f"the model encodes {len(bad)} clip(s) to a non-finite "
                        f"latent, first {keys[int(bad[0])]}: retrain the run")  # fmt: skip
    dataset = load_dataset(data or run.cfg.data)
    clips = [dataset.clip(k) for k in keys]
    depth = np.array([c.meta.depth_m or math.nan for c in clips], dtype=float)
    force = np.array(
        [c.phase_force(run.cfg.force_samples).mean() if c.meta.has_force else math.nan
         for c in clips]
    )  # fmt: skip
    x = ex.x if keep_x else None
    alive = alive_fraction(ex.x) if run.cfg.model == "points" else None
    feats = clip_force_features(run, ex.x, clips, tracks)
    motion = clip_motion_features(ex.x) if run.cfg.model == "points" else None
    pcs, appear, new_basis = None, None, None
    if run.cfg.model == "points":
        appear = clip_appearance_feats(clips, tracks or run.cfg.tracks)
        train = np.asarray(splits) == "train"
        if basis is None:
            own = data is None and train.sum() >= 2 and refit_basis
            if own:
                basis = new_basis = fit_track_basis(run, ex.x[train], save=False)
            else:
                basis = load_track_basis(run)
        pcs = basis.project(ex.x, data or run.path)
    named = dataset_beds(dataset)
    return Embedding(
        list(keys),
        list(ex.materials),
        list(splits),
        raw,
        force,
        depth,
        x,
        alive,
        feats,
        motion,
        pcs,
        appear,
        [named.get(k) or k for k in keys],
        new_basis,
    )


def clip_appearance_feats(clips: list, tracks_root: str | Path) -> np.ndarray:
    """appearance.track_appearance of each clip's video over its tracked ROI and frames:
    [K, A] (NaN rows where the backdrop is not plain). Each clip is read once per process (the
    seeds and leave-one-material-out runs of `gmvh analyze` embed the same clips again)."""
    from tqdm import tqdm

    from gmvh_core.tracking.result import tracks_path

    def stamp(p: Path) -> tuple[int, int]:
        st = p.stat() if p.is_file() else None
        return (st.st_mtime_ns, st.st_size) if st else (0, 0)

    rows = []
    for c in tqdm(clips, desc="appearance", unit="clip", leave=False):
        path = tracks_path(tracks_root, c.material, c.clip_id)
        key = (stamp(path), stamp(c.video_path))
        rows.append(_appearance_of(str(c.video_path), str(path), c.meta.entry_edge, key))
    return np.stack(rows)


@functools.lru_cache(maxsize=8192)
def _appearance_of(video: str, tracks_file: str, clip_edge: str | None, stamp: tuple) -> np.ndarray:
    """track_appearance of one clip's video and its tracks.npz (stamp: their files' mtimes and
    sizes, so a re-tracked or re-made clip is read again)."""
    from gmvh_core.analysis.appearance import track_appearance
    from gmvh_core.tracking.result import TrackResult

    out = track_appearance(video, TrackResult.load(tracks_file), clip_edge)
    out.setflags(write=False)
    return out


def fit_track_basis(run, x_train: np.ndarray | None = None, save: bool = True) -> TrackBasis:
    """The tracks basis of a points run (`latent_dim` components of its seen-train clips'
    inputs), saved as RUN/track_basis.npz unless not `save`; `x_train` are those inputs when
    already loaded."""
    if x_train is None:
        keys = sorted(k for k, s in run.split.part_of().items() if s == "train")
        x_train = run.examples(keys).x
    basis = TrackBasis.fit(x_train, run.cfg.latent_dim)
    if save:
        basis.save(run.path / BASIS_NAME)
    return basis


def load_track_basis(run) -> TrackBasis:
    """RUN/track_basis.npz (fit and saved first when missing, e.g. a run embedded before it)."""
    path = run.path / BASIS_NAME
    if path.is_file():
        return TrackBasis.load(path)
    if not Path(run.cfg.data).is_dir():  # (a run sent without it)
        raise GmvhError(path, "not there, nor the run's data set to fit it from "
                        f"({run.cfg.data}): send the run's {BASIS_NAME} with it (`gmvh embed` "
                        "writes it), or give the data set (gmvh train ... --resume)")  # fmt: skip
    from gmvh_core.learn.clips import check_clips_of

    check_clips_of(run.path, run.cfg.data)  # (fit from other recordings at its path, and kept)
    return fit_track_basis(run)


def check_own_latents(emb: Embedding, where: Path | str | None) -> None:
    """`check_latent_spread` of a run's own seen-train latents, with their materials."""
    own = np.asarray(emb.splits) == "train"
    check_latent_spread(emb.raw[own], where,
                        [m for m, t in zip(emb.materials, own, strict=True) if t])  # fmt: skip


def clip_force_features(run, x: np.ndarray, clips: list, tracks=None) -> np.ndarray | None:
    """ood.force_features of clips (model inputs x [K, ...]) with a force recording: [K, 2]
    (NaN rows for clips without force); None for a run that does not predict force."""
    from gmvh_core.analysis.ood import FORCE_FEATURES, force_features

    if run.cfg.model == "classifier":
        return None
    out = np.full((len(clips), len(FORCE_FEATURES)), np.nan)
    have = [k for k, c in enumerate(clips) if c.meta.has_force]
    if have:
        raw = run.force_targets([clips[k] for k in have], tracks)  # (the model's window)
        pred = run.predict(x[have])
        out[have] = force_features(raw, pred, run.normalize_force(raw))
    return out


def alive_fraction(x: np.ndarray) -> np.ndarray:
    """Fraction of alive track entries of each clip (featurized tracks [K, C, T, R, N]): [K]."""
    return np.asarray(x[:, -1].reshape(len(x), -1).mean(axis=1), dtype=float)  # mask: last


def embed_run(run, keep_x: bool = False, refit_basis: bool = False) -> Embedding:
    """Every clip of the run's split (`refit_basis`: see embed_keys)."""
    part = run.split.part_of()
    keys = sorted(part)
    return embed_keys(run, keys, [part[k] for k in keys], keep_x=keep_x, refit_basis=refit_basis)


def check_external(run_dir: str | Path, data: str | Path, tracks: str | Path, flag: str) -> Dataset:
    """Another data set (given as `flag`), loaded, once it is not the run's own (`gmvh embed
    --data` of it wrote every clip again as "external", exit 0) and its `tracks` are of it
    and tracked as the run's own were (RUN/inputs.json: tracks of another backend of the same
    shape gave latents of another kind of input, exit 0); else a GmvhError."""
    from gmvh_core.learn.inputs import check_tracked_alike
    from gmvh_core.tracking.dataset import check_tracks_of

    cfg_path = Path(run_dir) / "config.json"
    raw = read_json(cfg_path) if cfg_path.is_file() else None  # (load_run names a bad one)
    own = raw.get("data") if isinstance(raw, dict) else None
    if isinstance(own, str) and Path(data).resolve() == Path(own).resolve():
        raise GmvhError(data, f"{flag}: this is the run's own data set (its clips are scored "
                        "as seen or unseen already); give another data set")  # fmt: skip
    dataset = load_dataset(data)
    check_tracks_of(tracks, data)
    fix = f"track {data} as the run's own clips were (inputs.json's track_config)"
    check_tracked_alike(Path(run_dir), tracks, [c.key for c in dataset.clips], fix)
    return dataset


def embed_external(
    run, data: str | Path, tracks: str | Path, basis: TrackBasis | None = None, flag: str = "--data"
) -> Embedding:
    """Every clip of another data set (split "external"), on `basis` (a points run's; its
    saved one when not given)."""
    keys = [c.key for c in check_external(run.path, data, tracks, flag).clips]
    if basis is None and run.cfg.model == "points":
        basis = load_track_basis(run)
    return embed_keys(run, keys, ["external"] * len(keys), str(data), str(tracks), basis=basis)


def calibrate(emb: Embedding, known: Known, cfg: CalibrationConfig) -> Calibration:
    """Calibration on the embedding's seen clips (true sizes/densities only for the force law)."""
    size = np.array([known.size_mm.get(m, math.nan) for m in emb.materials])
    dens = np.array([known.density_kg_m3.get(m, math.nan) for m in emb.materials])
    forces = None
    if np.isfinite(emb.force_n).any():
        forces = ClipForces(emb.force_n, emb.depth_m, size, dens)
    cal = build_calibration(
        emb.raw.astype(float),
        emb.materials,
        emb.splits,
        (known.size, known.size_kind),
        (known.density, known.density_kind),
        cfg,
        forces,
        emb.force_feats,
        emb.motion_feats,
        emb.track_pcs,
        emb.appearance_feats,
    )
    o = cal.ood_score
    if o is not None and emb.beds is not None:
        held = [i for i, s in enumerate(emb.splits) if s in ("val", "test")]
        o.n_heldout_beds = _bed_count(emb, held)
        if o.n_heldout_force and emb.force_feats is not None:
            with_force = [i for i in held if np.isfinite(emb.force_feats[i]).all()]
            o.n_heldout_beds_force = _bed_count(emb, with_force)
    return cal


def _bed_count(emb: Embedding, rows: list[int]) -> int:
    """How many settled beds the clips `rows` of an embedding lie on."""
    assert emb.beds is not None
    return len({(emb.materials[i], emb.beds[i]) for i in rows})


def latents_csv(emb: Embedding, z: np.ndarray) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["clip", "material", "split", *[f"z{i}" for i in range(z.shape[1])]])
    for k, m, s, row in zip(emb.keys, emb.materials, emb.splits, z, strict=True):
        w.writerow([k, m, s, *[f"{v:.6g}" for v in row]])
    return out.getvalue()


def by_material_csv(emb: Embedding, z: np.ndarray, cal: Calibration) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["material", "kind", "n_clips", *[f"z{i}" for i in range(z.shape[1])]])
    mats = np.asarray(emb.materials)
    for name in sorted(set(emb.materials)):
        kind = cal.material_split.get(name, "external")
        mean = z[mats == name].mean(axis=0)
        w.writerow([name, kind, int((mats == name).sum()), *[f"{v:.6g}" for v in mean]])
    return out.getvalue()


def seen_pairs(emb: Embedding, z: np.ndarray, known: Known) -> list[PairScore]:
    """Axis-pair ranking on the seen materials only (train/val/test clips)."""
    seen = np.isin(emb.splits, SEEN_SPLITS)
    mats = [m for m, s in zip(emb.materials, seen, strict=True) if s]
    names = set(mats)
    return rank_axis_pairs(
        z[seen],
        mats,
        {m: v for m, v in known.size.items() if m in names},
        {m: v for m, v in known.density.items() if m in names},
    )


def load_known(
    dataset_root: str | Path, marks: str | Path | None, run_dir: Path | None = None
) -> Known:
    """The catalog's values of a data set, or the class marks (`run_dir`: the run a saved
    session given as marks must belong to)."""
    dataset = load_dataset(dataset_root)
    known = from_dataset(dataset)
    return apply_marks(known, marks, dataset.materials, run_dir) if marks else known


@dataclass
class EmbedResult:
    """What `gmvh embed` wrote."""

    latents: Path  # latents.csv (or --out)
    by_material: Path  # latents_by_material.csv
    calibration: Path  # calibration.json
    pairs: Path | None  # axis_pairs.json (own data set only)
    ranking: list[PairScore]  # ranking of the seen materials (empty for external data)
    chosen: PairScore | None  # the best pair or the user's --pair
    notes: list[str] = field(default_factory=list)  # why a property ranks no pair


def own_embedding(
    run_dir: Path,
    marks: str | Path | None,
    cfg: CalibrationConfig,
    pair: tuple[int, int] | None = None,
):
    """Embed a run's own split and calibrate on it: (run, embedding, known, calibration).
    The marks and `pair` are checked first: the embedding takes minutes on a large run."""
    from gmvh_core.learn.run import check_data_there, load_run

    run = load_run(run_dir)
    check_data_there(run)
    known = load_known(run.cfg.data, marks, run_dir)
    if pair is not None:
        check_pair(pair, run.cfg.latent_dim)
    emb = embed_run(run, refit_basis=True)  # the basis saved with this calibration
    check_own_latents(emb, run_dir)
    return run, emb, known, calibrate(emb, known, cfg)


def save_calibration(run_dir: Path, emb: Embedding, cal: Calibration) -> Path:
    """RUN/calibration.json, and the tracks basis fit with it (own_embedding's), together."""
    if emb.new_basis is not None:
        emb.new_basis.save(run_dir / BASIS_NAME)
    return cal.save(run_dir / CALIBRATION_NAME)


def run_embed(
    run_dir: str | Path,
    data: str | Path | None = None,
    tracks: str | Path | None = None,
    out: str | Path | None = None,
    marks: str | Path | None = None,
    pair: tuple[int, int] | None = None,
    cfg: CalibrationConfig | None = None,
) -> EmbedResult:
    """Embed, calibrate and rank axis pairs; write the files into the run folder."""
    run_dir = Path(run_dir)
    if out and data is None and Path(out).resolve() == (run_dir / LATENTS_NAME).resolve():
        out = None  # (the run's own latents where they go anyway)
    if out:
        check_latents_out(Path(out))
    if data is not None and tracks is None:
        raise GmvhError(data, "--data needs --tracks (the tracks of that data set)")
    if tracks is not None and data is None:
        raise GmvhError(tracks, "--tracks needs --data (the data set these tracks are of; "
                        "the run's own clips are embedded with the run's own tracks)")  # fmt: skip
    if data is not None and pair is not None:
        raise GmvhError(
            data,
            "--pair chooses the axis pair of the run's own embedding, and with --data no "
            "ranking is made: run `gmvh embed RUN --pair I,J`",
        )
    wanted = cfg or CalibrationConfig()
    if data is not None and marks is None:
        saved = _fresh_calibration(run_dir, wanted)
        if saved is not None:  # another data set through the run as it is: RUN is not touched
            from gmvh_core.learn.run import load_run

            assert tracks is not None
            if not out:  # (it embedded every clip, then failed to write into a read-only run)
                check_writes_into(run_dir, "gmvh embed --data", "the other data set's latents "
                                  "(or give --out FILE elsewhere)")  # fmt: skip
            emb = embed_external(load_run(run_dir), data, tracks)
            return _write_latents(emb, saved.normalize(emb.raw), saved, out,
                                  external_latents_path(run_dir, data),
                                  run_dir / CALIBRATION_NAME, data=data)  # fmt: skip
    more = (
        "" if data is None else " (with --data, only a run calibrated with these settings is not)"
    )
    check_writes_into(run_dir, "gmvh embed", f"its latents, calibration and axis ranking{more}")
    if data is not None and tracks is not None:  # (embed_external checks it too, but only
        check_external(run_dir, data, tracks, "--data")  # after minutes of the run's clips)
    try:
        run, emb, known, cal = own_embedding(run_dir, marks, wanted, pair)
    except GmvhError as exc:  # the calibration's own problems name the run
        if exc.where is not None:
            raise
        raise GmvhError(run_dir, exc.problem) from None
    if pair is not None:
        check_pair(pair, emb.raw.shape[1])  # before anything is written
    # the run's own clips, ranked, written beside the calibration made from them (with --data
    # too, when the calibration is made again: RUN/latents.csv and its pairs must not stay
    # of an older calibration)
    z_own = cal.normalize(emb.raw)
    try:
        ranking = seen_pairs(emb, z_own, known)
    except GmvhError as exc:  # (latents of another shape): name the run, write nothing
        if exc.where is not None:
            raise
        raise GmvhError(run_dir, f"{exc.problem} (its seen materials)") from None
    chosen = choose_pair(ranking, pair, z_own.shape[1])
    seen = [m for m, sp in zip(emb.materials, emb.splits, strict=True) if sp in SEEN_SPLITS]
    notes = unranked_notes(seen, known.size, known.density, pair)
    ext = None
    if data is not None:
        assert tracks is not None
        # (on the basis this calibration was made with; a bad --data fails before anything
        # is written)
        ext = embed_external(run, data, tracks, emb.new_basis)
    # the latents, their axis ranking, the tracks basis and calibration.json (with the model it
    # is of: what says the run's results are stale) appear together: an embed cut short, or
    # stopped by a full disk, leaves the run's earlier files as they were
    cal_path = run_dir / CALIBRATION_NAME
    with atomic_group():
        pairs_path = atomic_write_json(
            run_dir / PAIRS_NAME,
            {"chosen": [chosen.i, chosen.j], "chosen_by": "ranking" if pair is None else "--pair",
             "pairs": [p.to_json() for p in ranking],
             "projection": "least-squares direction of value ranks on per-material means",
             "provenance": provenance()},
        )  # fmt: skip
        own_out = run_dir / LATENTS_NAME
        res = _write_latents(emb, z_own, cal, out if ext is None else None, own_out, cal_path,
                             own=True)  # fmt: skip
        if ext is None:
            save_calibration(run_dir, emb, cal)
            return replace(res, pairs=pairs_path, ranking=ranking, chosen=chosen, notes=notes)
        default_out = external_latents_path(run_dir, str(data))  # (ext: data is given)
        res = _write_latents(ext, cal.normalize(ext.raw), cal, out, default_out, cal_path,
                             data=data)  # fmt: skip
        save_calibration(run_dir, emb, cal)
    return replace(res, pairs=pairs_path)  # (no ranking shown: it is of the run's own clips)


def _fresh_calibration(run_dir: Path, wanted: CalibrationConfig) -> Calibration | None:
    """RUN/calibration.json when it is current and was made with `wanted`'s settings (else
    None: it is made again). One made on the user's class marks is kept too."""
    path = run_dir / CALIBRATION_NAME
    if not path.is_file():
        return None
    from gmvh_core.analysis.known import data_set_drift
    from gmvh_core.learn.run import load_run

    cal = Calibration.load(path)
    if cal.stale(run_dir) is not None or cal.settings() != wanted:
        return None
    why = data_set_drift(cal, Path(load_run(run_dir).cfg.data))
    if why is not None:
        log.info("%s %s: calibrating again", path, why)
    return cal if why is None else None


LATENTS_HEADER = "clip,material,split,"  # how a latents CSV (or its by-material one) starts
BY_MATERIAL_HEADER = "material,"


def users_pair(run_dir: str | Path) -> tuple[int, int] | None:
    """The axis pair RUN/axis_pairs.json holds where the user chose it (`gmvh embed --pair`;
    in a file of before `chosen_by`, a chosen pair that is not the ranking's first), else None
    (also for a file that is not one of `gmvh embed`'s: it is made again anyway)."""
    path = Path(run_dir) / PAIRS_NAME
    try:
        rec = json.loads(path.read_text())
        chosen = tuple(rec["chosen"])
        ranked = [(p["i"], p["j"]) for p in rec["pairs"]]
    except (OSError, ValueError, TypeError, KeyError):
        return None
    by = rec.get("chosen_by")
    if chosen not in ranked or by == "ranking" or (by is None and chosen == ranked[0]):
        return None
    return int(chosen[0]), int(chosen[1])


EXTERNAL_INDEX = "external_latents.json"  # RUN's {file name: the data set it embeds}


def external_latents_path(run_dir: Path, data: str | Path) -> Path:
    """Where `gmvh embed RUN --data DATA` writes by default, and the workbench finds DATA's
    clips: the file RUN/external_latents.json records for DATA (by its resolved path), else
    RUN/latents_<DATA's name>.csv, or latents_data_<name>.csv for a name that would read as a
    by-material file (a data set named by_material would replace the run's own
    latents_by_material.csv). When that name is recorded for another data set (two folders
    named `data`: the second replaced the first's latents, which the workbench then placed
    as the first's clips), latents_<name>-<8 hex digits of DATA's path>.csv."""
    import hashlib

    where = Path(str(data)).resolve()
    index = read_external_index(Path(run_dir))
    mine = [f for f, d in index.items() if d == str(where)]
    if mine:
        return Path(run_dir) / sorted(mine)[0]
    name = where.name
    if name.startswith("by_material"):
        name = f"data_{name}"
    base = f"latents_{name}.csv"
    if base in index:  # (of another data set)
        return (
            Path(run_dir)
            / f"latents_{name}-{hashlib.sha256(str(where).encode()).hexdigest()[:8]}.csv"
        )
    return Path(run_dir) / base


def read_external_index(run_dir: Path) -> dict[str, str]:
    """RUN/external_latents.json's {latents file name: resolved data set path} ({} when none,
    or unreadable: then names are as before it, by the data set's folder name alone)."""
    path = run_dir / EXTERNAL_INDEX
    if not path.is_file():
        return {}
    try:
        raw = read_json(path)
    except GmvhError:
        return {}
    files = raw.get("files") if isinstance(raw, dict) else None
    if not isinstance(files, dict):
        return {}
    return {str(k): str(v) for k, v in files.items() if isinstance(v, str)}


def _record_external(run_dir: Path, lat_path: Path, data: str | Path) -> None:
    """Record in RUN/external_latents.json that `lat_path` holds `data`'s clips (in the
    caller's atomic group, with the file itself)."""
    index = read_external_index(run_dir)
    index[lat_path.name] = str(Path(str(data)).resolve())
    atomic_write_json(run_dir / EXTERNAL_INDEX, {"files": dict(sorted(index.items())),
                                                 "provenance": provenance()})  # fmt: skip


def by_material_path(lat_path: Path) -> Path:
    """Where the per-material means of a latents CSV go: latents*.csv ->
    latents_by_material*.csv, another NAME.csv -> NAME.by_material.csv."""
    if lat_path.stem.startswith("latents"):
        return lat_path.with_name(lat_path.stem.replace("latents", "latents_by_material") + ".csv")
    return lat_path.with_suffix(".by_material.csv")


def check_latents_out(out: Path) -> None:
    """Refuse an --out that would replace what is not an earlier latents CSV (a checkpoint, a
    clip's tracks or force), or lies inside a data set, tracks folder or run (a run's own
    latents.csv is written by `gmvh embed RUN` without --out)."""
    check_out_file(out, probe=True)
    check_not_inside_outputs(out, "--out")
    for path, header in ((out, LATENTS_HEADER), (by_material_path(out), BY_MATERIAL_HEADER)):
        check_replaces_own(path, functools.partial(_starts_with, header=header),
                           "a latents CSV gmvh wrote", "--out")  # fmt: skip


def _starts_with(path: Path, header: str) -> bool:
    try:
        with path.open("rb") as f:
            return f.read(len(header)) == header.encode()
    except OSError:
        return False


def _write_latents(
    emb: Embedding, z: np.ndarray, cal: Calibration, out: str | Path | None, default_out: Path,
    cal_path: Path, own: bool = False, data: str | Path | None = None,
) -> EmbedResult:  # fmt: skip
    """The latents CSV and its per-material means at `out` (else `default_out`); a run's own
    clips (`own`) always go to `default_out` too, beside the calibration made from them (so
    that `gmvh pairs RUN` reads what calibrated the run). Another data set's (`data`) written
    to `default_out` is recorded in the run's external_latents.json."""
    lat_path = Path(out) if out else default_out
    text, means = latents_csv(emb, z), by_material_csv(emb, z, cal)
    targets = [lat_path] + ([default_out] if own and out else [])
    with atomic_group():  # (a full disk) each latents CSV goes with its means, or neither
        for path in targets:
            atomic_write_text(path, text)
            atomic_write_text(by_material_path(path), means)
        if data is not None and not out:
            _record_external(cal_path.parent, lat_path, data)
    return EmbedResult(lat_path, by_material_path(lat_path), cal_path, None, [], None)


def read_latents(path: str | Path) -> tuple[list[str], list[str], list[str], np.ndarray]:
    """Parse latents.csv: (clip keys, materials, splits, z [K, l] finite), or a GmvhError
    naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise GmvhError(path, "latents not found (run `gmvh embed RUN` first)")
    try:
        rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"))))
    except UnicodeDecodeError:
        raise GmvhError(path, "not a text CSV (not UTF-8)") from None
    if not rows or rows[0][:3] != ["clip", "material", "split"] or len(rows[0]) < 5:
        raise GmvhError(path, "header must be clip,material,split,z0,z1,... (two z at least)")
    dims = rows[0][3:]
    if dims != [f"z{i}" for i in range(len(dims))]:
        raise GmvhError(path, f"latent columns must be z0..z{len(dims) - 1}, got {','.join(dims)}")
    body = [r for r in rows[1:] if r]
    if not body:
        raise GmvhError(path, "no clips in the latents file")
    for line, r in enumerate(rows[1:], start=2):
        if r and len(r) != len(rows[0]):
            raise GmvhError(path, f"line {line} has {len(r)} fields, not the header's "
                            f"{len(rows[0])}")  # fmt: skip
    try:
        z = np.array([[decimal(v) for v in r[3:]] for r in body], dtype=float)
    except ValueError as exc:
        raise GmvhError(path, f"non-numeric latent ({exc})") from None
    if not np.isfinite(z).all():
        row = int(np.flatnonzero(~np.isfinite(z).all(axis=1))[0])
        raise GmvhError(path, f"clip {body[row][0]}: latent not finite (NaN or infinite)")
    if len(z) and (big := np.abs(z).max(axis=1) > MAX_LATENT).any():  # (1e308 overflowed
        row = int(np.flatnonzero(big)[0])  # the pairs' ranking and the workbench's floats)
        raise GmvhError(path, f"clip {body[row][0]}: latent {np.abs(z[row]).max():g} in size is "
                        f"out of range (normalized latents lie within {MAX_LATENT:g}; a hand "
                        "edit?)")  # fmt: skip
    return [r[0] for r in body], [r[1] for r in body], [r[2] for r in body], z


def split_clips(split: dict[str, Any]) -> set[str]:
    """The clip keys (material/clip) a run's split.json lists, as written (not
    `unseen_materials`' names)."""
    return {k for v in split.values() if isinstance(v, list)
            for k in v if isinstance(k, str) and "/" in k}  # fmt: skip


def check_latents_of_run(
    path: Path,
    latent_dim: int,
    split: dict[str, Any],
    keys: list[str],
    mats: list[str],
    splits: list[str],
    z: np.ndarray,
) -> None:
    """GmvhError unless the latents file at `path` is the run's own: of its `latent_dim`, and
    each clip in the part of the run's `split` (split.json as written) the file says, under
    its own material (a hand edit, or another run's file, was ranked as it stood)."""
    from gmvh_core.learn.data import SPLITS

    if z.shape[1] != latent_dim:
        raise GmvhError(path, f"{z.shape[1]} latent columns, the run's latent_dim is "
                        f"{latent_dim}: another run's file? (`gmvh embed RUN` writes "
                        "it)")  # fmt: skip
    part = {k: s for s in SPLITS for k in split.get(s, []) if isinstance(k, str)}
    if len(set(keys)) != len(keys):
        raise GmvhError(path, "a clip is listed twice (`gmvh embed RUN` writes it again)")
    for key, mat, sp in zip(keys, mats, splits, strict=True):
        if part.get(key) != sp or key.split("/")[0] != mat:
            said = "not in the run's split" if key not in part else f"{part[key]} in the split"
            raise GmvhError(path, f"clip {key} ({mat}, {sp}) is {said}; this is not the run's "
                            "own latents file (`gmvh embed RUN` writes it again)")  # fmt: skip


def check_latents_of_calibration(
    path: Path, cal_path: Path, mats: list[str], splits: list[str], z: np.ndarray
) -> None:
    """GmvhError unless the training clips' latents in the file at `path` are those the run's
    calibration (`cal_path`, written with it by `gmvh embed`) was made from, material by
    material to the file's 6 decimals: another run of the same data and split passed every
    check of clips and splits, and was ranked as this run's. Nothing is said without a
    calibration, or of one that does not hold its reference latents (its reader says so)."""
    if not cal_path.is_file():
        return
    try:
        raw = read_json(cal_path)
    except GmvhError:
        return
    ref, ref_mats = raw.get("ref_latents"), raw.get("ref_materials")
    if not isinstance(ref, list) or not isinstance(ref_mats, list) or len(ref) != len(ref_mats):
        return
    try:
        ref_z = np.asarray(ref, dtype=np.float64).reshape(len(ref), -1)
    except (TypeError, ValueError):
        return
    if ref_z.shape[1] != z.shape[1]:
        return  # (check_calibration_dim's to say)
    train, names = np.asarray(splits) == "train", np.asarray(mats)
    for mat in sorted(set(map(str, ref_mats)) | set(names[train])):
        mine, theirs = z[train & (names == mat)], ref_z[np.asarray(ref_mats) == mat]
        same = len(mine) == len(theirs) and np.allclose(
            mine.sum(0), theirs.sum(0), atol=1e-5 * max(len(mine), 1)
        )
        if not same:
            raise GmvhError(path, f"its training clips' latents ({mat}) are not those "
                            f"{cal_path.name} was made from: another run's file, or edited "
                            "(`gmvh embed RUN` writes both again)")  # fmt: skip


def rank_from_file(
    run_dir: str | Path, marks: str | Path | None, pair: tuple[int, int] | None
) -> tuple[list[PairScore], PairScore, list[str]]:
    """Re-rank axis pairs from RUN/latents.csv (seen clips) with the catalog or class marks:
    the ranking, the chosen pair and `unranked_notes`."""
    run_dir = Path(run_dir)
    from gmvh_core.learn.config import TrainConfig

    keys, mats, splits, z = read_latents(run_dir / LATENTS_NAME)
    cfg = TrainConfig.from_json(read_json(run_dir / "config.json"), run_dir / "config.json")
    split = read_json(run_dir / "split.json")  # (as written: the lists it holds)
    split = split if isinstance(split, dict) else {}
    check_latents_of_run(run_dir / LATENTS_NAME, cfg.latent_dim, split, keys, mats, splits, z)
    clips = split_clips(split)
    if missing := sorted(clips - set(keys)):  # (a cut file was ranked on what it held)
        raise GmvhError(run_dir / LATENTS_NAME, f"no row for {len(missing)} of the run's "
                        f"{len(clips)} clips (e.g. {missing[0]}): not the run's whole "
                        "embedding (run `gmvh embed RUN`)")  # fmt: skip
    check_latents_of_calibration(run_dir / LATENTS_NAME, run_dir / CALIBRATION_NAME, mats,
                                 splits, z)  # fmt: skip
    known, notes = known_for_ranking(run_dir, Path(cfg.data), marks, sorted(set(mats)))
    emb = Embedding(keys, mats, splits, z, np.zeros(len(z)), np.zeros(len(z)))
    try:
        ranking = seen_pairs(emb, z, known)
    except GmvhError as exc:
        if exc.where is not None:
            raise
        raise GmvhError(run_dir / LATENTS_NAME, exc.problem) from None
    seen = [m for m, sp in zip(mats, splits, strict=True) if sp in SEEN_SPLITS]
    notes += unranked_notes(seen, known.size, known.density, pair)
    return ranking, choose_pair(ranking, pair, z.shape[1]), notes


def known_for_ranking(
    run_dir: Path, data: Path, marks: str | Path | None, materials: list[str]
) -> tuple[Known, list[str]]:
    """What ranks a run's axis pairs: the catalog of its data set `data`, or the class marks
    over it; for a run sent without its data set, the marks alone (their names checked against
    the run's `materials`) or the catalog values its calibration was made on (`gmvh pairs` of
    such a run failed naming the data set). Notes say which, when the data set is not there."""
    if (data / DATASET_NAME).is_file():
        return load_known(data, marks, run_dir), []
    gone = f"the run's data set {data} is not here: "
    if marks:
        known = apply_marks(Known(), marks, materials, run_dir)
        return known, [gone + "the marks alone rank the pairs (a session's marks without the "
                       "catalog's classes under them)"]  # fmt: skip
    path = run_dir / CALIBRATION_NAME
    if not path.is_file():
        raise GmvhError(data, "the run's data set is not here, nor a calibration of the run "
                        f"({path}) holding its catalog values: give --marks, or the data set "
                        "at this path")  # fmt: skip
    cal = Calibration.load(path)
    if "class" in (cal.size_kind, cal.density_kind):
        raise GmvhError(path, f"was made on class marks and the run's data set {data} is not "
                        "here to give the catalog's values: give --marks")  # fmt: skip
    known = Known(size=dict(cal.size_known), density=dict(cal.density_known))
    return known, [gone + f"the catalog values its calibration ({path}) was made on rank the pairs"]
