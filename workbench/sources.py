"""What the workbench reads: a RUN folder and the DATA and TRACKS it was trained on.

Everything optional degrades to a logged warning (kept in `RunData.warnings` for the panel):
a RUN without latents shows no latent map, one without a model shows no predicted force.
"""

from __future__ import annotations

import logging
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.analysis import rank_axis_pairs as core_rank
from gmvh_core.analysis.known import UNMARKED
from gmvh_core.analysis.stats import DENSITY_CLASSES, SEEN_SPLITS, SIZE_CLASSES
from gmvh_core.errors import GmvhError
from gmvh_core.io import number, read_json
from gmvh_core.learn.clips import check_clips_of, compare_clips
from gmvh_core.recording import Clip, Dataset, load_dataset
from gmvh_core.tracking.result import TrackResult, failed_clips, tracks_path

log = logging.getLogger(__name__)


@dataclass
class LatentTable:
    """`RUN/latents.csv`: one row per clip. C clips, l latent dimensions."""

    keys: list[str]  # [C] material/clip
    materials: list[str]  # [C]
    splits: list[str]  # [C] train, val, test or unseen
    z: np.ndarray  # float64 [C, l]

    @property
    def dim(self) -> int:
        return int(self.z.shape[1])


@dataclass(frozen=True)
class PairScore:
    """How well latent dimensions (i, j) order the materials by size and density
    (the workbench's view of `gmvh_core.analysis.PairScore`; `*_loo` are leave-one-material-out
    rank correlations, `score` their mean, `*_rho` the in-sample ones)."""

    i: int
    j: int
    size_rho: float
    density_rho: float
    score: float
    size_loo: float = float("nan")
    density_loo: float = float("nan")

    def to_json(self) -> dict[str, float]:
        keys = ("i", "j", "size_rho", "density_rho", "score", "size_loo", "density_loo")
        return {k: getattr(self, k) for k in keys}

    def label(self) -> str:
        return (
            f"z{self.i}/z{self.j}: score {fmt(self.score, '.2f')} (leave-one-material-out: size "
            f"{fmt(self.size_loo)}, density {fmt(self.density_loo)})"
        )


def fmt(value: float, spec: str = "+.2f") -> str:
    """A rank correlation as shown; 'n/a' where it is undefined (NaN: too few materials)."""
    return "n/a" if np.isnan(value) else format(value, spec)


@dataclass
class RunData:
    run: Path
    dataset: Dataset
    tracks: Path | None
    config: dict[str, Any]
    split: dict[str, list[str]]
    latents: LatentTable | None
    axis_pairs: list[PairScore]
    classes: dict[str, tuple[str, str]]  # material -> (size class, density class) from catalog
    model: Any | None
    warnings: list[str] = field(default_factory=list)
    external: bool = False  # the data set shown is another than the run's own (--data)

    @property
    def unseen(self) -> set[str]:
        """Materials held out of training."""
        keys = {k.split("/")[0] for k in self.split.get("unseen", [])}
        return (
            set(self.config.get("unseen") or [])
            | set(self.split.get("unseen_materials", []))
            | keys
        )

    def clip(self, key: str) -> Clip:
        return self.dataset.clip(key)

    def load_tracks(self, clip: Clip) -> TrackResult | None:
        if self.tracks is None:
            return None
        path = tracks_path(self.tracks, clip.material, clip.clip_id)
        if not path.is_file():
            log.warning("%s: no tracks for %s (run `gmvh track`)", path, clip.key)
            return None
        return self._read_tracks(clip, path)

    def folder_failed(self, clip: Clip) -> bool:
        """Whether `gmvh track` judged this clip's tracking in the tracks folder failed (its
        quality.json; False where there is none or it does not load: nothing to mark)."""
        if self.tracks is None:
            return False
        try:
            return bool(failed_clips(self.tracks, [clip.key]))
        except OSError:
            return False

    @staticmethod
    def _read_tracks(clip: Clip, path: Path) -> TrackResult:
        tracks = TrackResult.load(path)
        tracks.check_fits(clip.meta, path, clip.path)
        return tracks


def read_latents(path: Path) -> LatentTable:
    """Parse `latents.csv` (columns clip, material, split, z0..z{l-1}) as `gmvh embed` does."""
    from gmvh_core.analysis.embed import read_latents as read_table

    keys, materials, splits, z = read_table(path)
    return LatentTable(keys=keys, materials=materials, splits=splits, z=z)


def rank_axis_pairs(table: LatentTable, classes: dict[str, tuple[str, str]]) -> list[PairScore]:
    """Rank latent pairs by the user's class marks (`gmvh_core.analysis.rank_axis_pairs`) on
    the seen materials' clips (train/val/test rows), as `gmvh embed` does: held-out materials
    take no part. A table with no seen row (another data set embedded) is ranked whole."""
    seen = [k for k, s in enumerate(table.splits) if s in SEEN_SPLITS]
    rows = seen or list(range(len(table.materials)))
    mats = [table.materials[k] for k in rows]
    names = set(mats)
    sizes = {
        m: float(SIZE_CLASSES.index(s))
        for m, (s, _) in classes.items()
        if s in SIZE_CLASSES and m in names
    }
    densities = {
        m: float(DENSITY_CLASSES.index(d))
        for m, (_, d) in classes.items()
        if d in DENSITY_CLASSES and m in names
    }
    scores = core_rank(table.z[rows], mats, sizes, densities)
    return [
        PairScore(
            int(p.i),
            int(p.j),
            float(p.size_rho),
            float(p.density_rho),
            float(p.score),
            float(p.size_loo),
            float(p.density_loo),
        )
        for p in scores
    ]


def is_axis_pair(pair: Any) -> bool:
    """Two different latent dims [i, j] (ints, not bools, >= 0): a session's or embed's pair."""
    return (
        isinstance(pair, list)
        and len(pair) == 2
        and all(type(v) is int and v >= 0 for v in pair)
        and pair[0] != pair[1]
    )


def read_chosen_pair(path: Path, dim: int | None = None) -> tuple[int, int] | None:
    """The pair `gmvh embed` chose (`"chosen": [i, j]` in axis_pairs.json), None if it does
    not say; a `chosen` that is not two different dims (below `dim`) is an error."""
    raw = read_json(path)
    if not isinstance(raw, dict) or "chosen" not in raw:
        return None
    chosen = raw["chosen"]
    if not is_axis_pair(chosen):
        raise GmvhError(path, f"'chosen' must be two different latent dims [i, j], not {chosen!r}")
    if dim is not None and max(chosen) >= dim:
        raise GmvhError(path, f"'chosen' {chosen} is outside the run's {dim}-D latent")
    return chosen[0], chosen[1]


def _in_latent(pair: PairScore, dim: int) -> bool:
    return 0 <= pair.i < dim and 0 <= pair.j < dim and pair.i != pair.j


def read_axis_pairs(path: Path) -> list[PairScore]:
    """`RUN/axis_pairs.json`: a list of {i, j, size_rho, density_rho, score}, or {"pairs": [..]}."""
    raw = read_json(path)
    items = raw.get("pairs") if isinstance(raw, dict) else raw
    if not isinstance(items, list):
        raise GmvhError(path, "expected a list of pairs (or an object with a 'pairs' list)")
    try:
        return [
            PairScore(
                int(p["i"]),
                int(p["j"]),
                number(p.get("size_rho")),  # (left out of the file where undefined)
                number(p.get("density_rho")),
                number(p.get("score")),
                number(p.get("size_loo")),
                number(p.get("density_loo")),
            )
            for p in items
        ]
    except (KeyError, TypeError, ValueError) as exc:
        raise GmvhError(path, f"bad pair entry ({exc!r})") from None


def catalog_classes(dataset: Dataset, warnings: list[str]) -> dict[str, tuple[str, str]]:
    """Size and density classes per material: the catalog, else the clips' material_params."""
    classes: dict[str, tuple[str, str]] = {}
    for clip in dataset.clips:
        params = clip.meta.material_params or {}
        classes.setdefault(
            clip.material,
            (
                str(params.get("size_class") or UNMARKED),
                str(params.get("density_class") or UNMARKED),
            ),
        )
    if dataset.catalog_path.is_file():
        try:
            from gmvh_core.catalog import load_catalog

            catalog = load_catalog(dataset.catalog_path)
            for name, mat in catalog.materials.items():
                classes[name] = (mat.size_class or UNMARKED, mat.density_class or UNMARKED)
        except (ImportError, GmvhError, AttributeError) as exc:
            _warn(warnings, f"{dataset.catalog_path}: classes not read from catalog ({exc})")
    return classes


def _checked_latents(
    run: Path,
    config: dict[str, Any],
    split: dict[str, list[str]],
    table: LatentTable,
    warnings: list[str],
) -> LatentTable | None:
    """The run's latents when they are its own (`gmvh pairs` checks the same), else None and
    a warning: another run's or a hand-edited file is not drawn as this run's map."""
    from gmvh_core.analysis.embed import (
        check_latents_of_calibration,
        check_latents_of_run,
        split_clips,
    )
    from gmvh_core.learn.config import TrainConfig

    try:
        dim = TrainConfig.from_json(config, run / "config.json").latent_dim
        check_latents_of_run(run / "latents.csv", dim, split, table.keys, table.materials,
                             table.splits, table.z)  # fmt: skip
        clips = sorted(split_clips(split) - set(table.keys))
        if not clips:  # (a cut file's training clips are fewer than the calibration's: said
            # below, and drawn; a whole one of another run's is not this run's map)
            check_latents_of_calibration(run / "latents.csv", run / "calibration.json",
                                         table.materials, table.splits, table.z)  # fmt: skip
    except GmvhError as exc:
        _warn(warnings, f"{exc}; no latent map")
        return None
    if clips:  # (a hand-cut file was drawn with no word; the clip shown was off the map)
        _warn(warnings, f"{run / 'latents.csv'}: no row for {len(clips)} of the run's clips "
              f"(e.g. {clips[0]}): they are not on the latent map (run `gmvh embed`)")  # fmt: skip
    return table


def _moved_or_copied(own: Path, given: Path, split: dict[str, list[str]]) -> bool:
    """Whether `given` is the run's own data set at another place: its old folder holds the
    same recordings, or (gone) `given` holds every clip of the run's `split` (another data
    set, e.g. one embedded with `gmvh embed RUN --data`, does not)."""
    from gmvh_core.analysis.embed import split_clips
    from gmvh_core.recording import clip_meta_paths, same_recordings

    if own.is_dir():
        return same_recordings(own, given)
    keys = split_clips(split)
    have = {p.parent.relative_to(given).as_posix() for p in clip_meta_paths(given)}
    return bool(keys) and keys <= have


RUN_PREFIX = "run:"  # a run's own clip on the map of another data set whose clip has its name


def _with_external(
    own: LatentTable, run: Path, data: Path, tracks: Path | None, warnings: list[str]
) -> LatentTable:
    """The run's latent table and, after it, another data set's clips embedded with the run
    (`gmvh embed RUN --data DATA`: RUN/latents_<DATA>.csv, split `external`), so that its clips
    are placed on the latent map beside the run's materials; the run's own table alone (said)
    when that file is not there. The run's own clips named as one of its clips are keyed
    `run:material/cNNN` (RUN_PREFIX), so that a clip's key finds the clip shown."""
    from gmvh_core.analysis.embed import external_latents_path

    path = external_latents_path(run, data)
    if not path.is_file():
        how = (
            "gmvh embed " + shlex.join([str(run), "--data", str(data), "--tracks", str(tracks)])
            if tracks
            else f"gmvh embed {shlex.join([str(run), '--data', str(data)])} --tracks TRACKS"
        )
        _warn(warnings, f"{path}: not there, so {data}'s clips are not on the latent map "
              f"(`{how}` places them)")  # fmt: skip
        return own
    ext = read_latents(path)
    if ext.dim != own.dim:
        _warn(warnings, f"{path}: {ext.dim}-D latents, not the run's {own.dim}-D: left out")
        return own
    log.info("%s: %d clips of %s placed on the latent map", path, len(ext.keys), data)
    shown = set(ext.keys)  # (every data set names its clips material/c000...: the run's own
    # clip of a shown clip's name was the one found, its latent and split reported for it)
    return LatentTable(
        keys=[f"{RUN_PREFIX}{k}" if k in shown else k for k in own.keys] + ext.keys,
        materials=own.materials + ext.materials,
        splits=own.splits + ext.splits,
        z=np.concatenate([own.z, ext.z]),
    )


def _warn_if_older_than_the_model(run: Path, warnings: list[str]) -> None:
    """The latents, pairs and calibration are written together by `gmvh embed`: the
    calibration records the checkpoint, so a run trained since shows an older model's map."""
    from gmvh_core.analysis.calibrate import Calibration, made_from

    path = run / "calibration.json"
    if not path.is_file():
        return
    try:
        recorded = Calibration.load(path).model
    except GmvhError as exc:  # (was said at INFO only, when a clip was re-tracked)
        _warn(warnings, f"{exc}; re-tracked clips stay where they are on the map")
        return
    if recorded and not made_from(run, recorded):
        again = f"gmvh embed {shlex.quote(str(run))}"
        _warn(warnings, f"{run / 'latents.csv'}: made from an earlier checkpoint of this run "
              f"(trained since): run `{again}` for this model's latents")  # fmt: skip


def _warn(warnings: list[str], message: str) -> None:
    log.warning("%s", message)
    warnings.append(message)


def _load_model(run: Path, warnings: list[str]) -> Any | None:
    try:
        from gmvh_core.learn.run import load_run
    except ImportError:
        _warn(warnings, f"{run}: no predicted force (gmvh_core.learn is not installed)")
        return None
    try:
        return load_run(run)
    except (GmvhError, OSError, RuntimeError) as exc:
        _warn(warnings, f"{run}: no predicted force (model not loadable: {exc})")
        return None


def _path_from(config: dict[str, Any], key: str, override: str | Path | None) -> Path | None:
    if override is not None:
        return Path(override)
    value = config.get(key)
    return Path(value) if value else None


def load_run_data(
    run: str | Path,
    data: str | Path | None = None,
    tracks: str | Path | None = None,
    with_model: bool = True,
    tracks_from_session: bool = False,
) -> RunData:
    """Read a RUN folder and what it points to; optional parts become warnings. A `tracks`
    folder the user gave that is not there is an error; one a saved session remembers
    (`tracks_from_session`) that has gone since is a warning, as the run's own."""
    run = Path(run)
    if not run.is_dir():
        raise GmvhError(run, "run folder not found")
    if not (run / "config.json").is_file() and (run / "workbench.rrd").is_file():
        rrd = shlex.quote(str(run / "workbench.rrd"))
        raise GmvhError(run, f"an exported workbench folder, not a run: open its recording with "
                        f"`rerun {rrd}`, or its session with `gmvh workbench RUN --session "
                        "NAME` (its report.md says how)")  # fmt: skip
    config = read_json(run / "config.json")
    if not isinstance(config, dict):
        raise GmvhError(run / "config.json", "must hold a JSON object")
    data_path = _path_from(config, "data", data)
    if data_path is None:
        raise GmvhError(run / "config.json", "no 'data' path (pass --data)")
    if data is None and not Path(data_path).is_dir():  # (the run's own: moved with it?)
        raise GmvhError(data_path, "the run's data set folder is not there (moved?): give "
                        "--data DATA and --tracks TRACKS where they are now")  # fmt: skip
    dataset = load_dataset(data_path)
    warnings: list[str] = []
    split: dict[str, list[str]] = {}
    if (run / "split.json").is_file():
        raw = read_json(run / "split.json")
        if not isinstance(raw, dict):
            raise GmvhError(run / "split.json", "must map split names to lists of clip keys")
        # lists of clip keys (train, val, test, unseen, unseen_materials); other keys ignored
        split = {str(k): [str(x) for x in v] for k, v in raw.items() if isinstance(v, list)}
    tracks_root = _path_from(config, "tracks", tracks)
    gone = tracks is not None and tracks_root is not None and not tracks_root.is_dir()
    if gone:
        a_file = tracks_root is not None and tracks_root.exists()
        if not tracks_from_session:  # (a typo in --tracks)
            raise GmvhError(tracks_root, "a file, not a tracks folder" if a_file
                            else "tracks folder not found")  # fmt: skip
        what = "is a file, not a folder" if a_file else "is not there (moved or deleted?)"
        _warn(warnings, f"the session's tracks folder {tracks_root} {what}: no tracked points "
              "shown; give --tracks where they are now")  # fmt: skip
        tracks_root = None
    own_data = _path_from(config, "data", None)
    other_data = data is not None and (
        own_data is None or own_data.resolve() != data_path.resolve()
    )
    if other_data and own_data is not None:
        # the run's own data set, moved or copied: by path, or by every clip RUN/clips.json
        # records (other data may lie at the old path now); never another seed's set of those
        # clip names
        n, missing, other = compare_clips(run, data_path)
        ours = bool(n) and not missing and not other
        if not other and (ours or _moved_or_copied(own_data, data_path, split)):
            log.info("--data %s: the run's own data set, moved or copied (%s)", data, own_data)
            other_data = False  # (its clips are the run's: its latents and tracks are theirs)
    elif not other_data:  # (other recordings put at the run's own path were shown as its own)
        check_clips_of(run, data_path)
    if tracks is None and other_data and tracks_root is not None:
        # the run's own tracks are of its own data set: never shown on another one's clips
        _warn(warnings, f"--data {data} without --tracks: no tracked points shown (the run's "
              f"tracks {tracks_root} are of its own data set)")  # fmt: skip
        tracks_root = None
    elif tracks_root is None or not tracks_root.is_dir():
        if not gone:  # (said above)
            _warn(warnings, f"{run}: no tracks folder ({tracks_root}); no tracked points shown")
        tracks_root = None
    else:
        from gmvh_core.io import TRACKS_MARKER, output_around
        from gmvh_core.tracking.dataset import check_tracks_of

        around = output_around(tracks_root, itself=True)
        if around is not None and around[1] != TRACKS_MARKER:  # (a data set given as
            # --tracks was taken, every clip's tracks "not there")
            where = "is" if around[0] == tracks_root.resolve() else f"lies inside {around[0]},"
            raise GmvhError(tracks_root, f"this tracks folder {where} {around[2]} "
                            f"({around[1]}), not the tracks of `gmvh track`")  # fmt: skip
        check_tracks_of(tracks_root, data_path)  # (tracks of another data set: refused)
        if other_data:  # (truth tracks of another data set were fit and mapped as LK ones)
            _warn_other_tracking(run, tracks_root, dataset, warnings)
    latents = None
    if (run / "latents.csv").is_file():
        latents = read_latents(run / "latents.csv")
        _warn_if_older_than_the_model(run, warnings)
        latents = _checked_latents(run, config, split, latents, warnings)
    else:
        _warn(warnings, f"{run / 'latents.csv'}: not there (run `gmvh embed`); no latent map")
    if other_data and latents is not None:
        latents = _with_external(latents, run, data_path, tracks_root, warnings)
    classes = catalog_classes(dataset, warnings)
    pairs: list[PairScore] = []
    if (run / "axis_pairs.json").is_file():
        pairs = read_axis_pairs(run / "axis_pairs.json")
        if latents is not None and (bad := [p for p in pairs if not _in_latent(p, latents.dim)]):
            # (listed as z9/z2 of a 4-D latent in the report and the panel's ranking)
            _warn(warnings, f"{run / 'axis_pairs.json'}: {len(bad)} pair(s) outside the run's "
                  f"{latents.dim}-D latent (e.g. {bad[0].i},{bad[0].j}) left out of the "
                  "ranking (run `gmvh embed` again)")  # fmt: skip
            pairs = [p for p in pairs if _in_latent(p, latents.dim)]
    elif latents is not None:
        try:
            pairs = rank_axis_pairs(latents, classes)
        except GmvhError as exc:
            _warn(warnings, f"{run / 'latents.csv'}: axis pairs not ranked ({exc.problem})")
    model = _load_model(run, warnings) if with_model else None
    return RunData(
        run,
        dataset,
        tracks_root,
        config,
        split,
        latents,
        pairs,
        classes,
        model,
        warnings,
        external=other_data,
    )


def _warn_other_tracking(run: Path, tracks: Path, dataset: Any, warnings: list[str]) -> None:
    """Warn where another data set's tracks were tracked with other settings than the run's
    own (RUN/inputs.json): the model's force fit of them, and the latent, read another kind
    of input (`gmvh embed --data` refuses them; the clips and tracks are still shown)."""
    from gmvh_core.learn.inputs import check_tracked_alike

    try:
        check_tracked_alike(run, tracks, [c.key for c in dataset.clips],
                            "its force fits are not the model's reading of such clips")  # fmt: skip
    except GmvhError as exc:
        _warn(warnings, str(exc))


def predict_force(
    model: Any, tracks: TrackResult, clip: Clip
) -> tuple[np.ndarray, np.ndarray] | None:
    """(true, predicted) force over the model's force window (`fit_span`), in its normalized
    units: [T_f] each, or None."""
    if model is None or not clip.meta.has_force:
        return None
    if hasattr(model, "featurize"):  # the run's own features (pos, pos_disp, ...)
        x = model.featurize(tracks, clip.meta)[None]
    else:
        from gmvh_core.learn.data import featurize_tracks

        x = featurize_tracks(tracks, clip.meta)[None]
    if hasattr(model, "check_input"):  # e.g. re-tracked with another grid: explain, not crash
        model.check_input(x, clip.key)
    predicted = np.asarray(model.predict(x), dtype=np.float64).reshape(-1)
    from gmvh_core.learn.data import target_force

    window = fit_window(model)
    raw = target_force(clip, len(predicted), window, np.asarray(tracks.frame_index))
    true = np.asarray(model.normalize_force(raw), dtype=np.float64)
    return true.reshape(-1), predicted


def fit_window(model: Any) -> str:
    """The force window a model was trained on (runs before the field: the phase)."""
    return str(getattr(getattr(model, "cfg", None), "force_window", "phase"))


def fit_span(model: Any, tracks: TrackResult, clip: Clip) -> tuple[float, float]:
    """The span (s, the force's clock) of a force fit's T_f samples: its model's window."""
    from gmvh_core.learn.data import force_span

    return force_span(clip, fit_window(model), np.asarray(tracks.frame_index))
