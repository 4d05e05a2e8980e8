"""The ROI grid, its re-seeding schedule and the config."""

from __future__ import annotations

import numpy as np
import pytest
from tracking_helpers import TINY, cut_frames

from gmvh_core.errors import GmvhError
from gmvh_core.tracking.config import PRESETS, TrackConfig
from gmvh_core.tracking.grid import make_plan, measure_drift, row_positions


def test_default_preset_gives_paper_shape() -> None:
    cfg = PRESETS["default"]
    assert (cfg.steps, cfg.n_rows, cfg.grid_cols) == (155, 49, 12)
    plan = make_plan(cfg, (320, 40, 300, 400), "right", np.arange(155) + 70, drift_px=2.0)
    assert plan.query_xy.shape == (49, 12, 2)
    assert plan.row_start_step.tolist() == [0] * 11 + [4 * (j + 1) for j in range(38)]
    assert plan.row_start_step.max() < cfg.steps


def test_key_is_stable_and_follows_fields() -> None:
    a, b = TrackConfig(), TrackConfig()
    assert a.key() == b.key()
    assert a.key() != a.with_(grid_rows=10).key()
    assert a.key() != a.with_(backend="truth").key()
    with pytest.raises(GmvhError, match="unknown tracking option"):
        a.with_(bogus=1)


def test_drift_spacing_keeps_rows_evenly_spaced() -> None:
    drift, k, cfg = 1.5, TINY.reseed_every, TINY.with_(row_spacing="drift")
    plan = make_plan(cfg, (40, 10, 100, 100), "right", np.arange(24), drift_px=drift)
    assert plan.spacing_px == pytest.approx(k * drift)
    x = plan.query_xy[..., 0]  # R N
    # initial rows: row 0 deepest, last initial row half a spacing inside the right edge
    assert np.allclose(np.diff(x[: TINY.grid_rows, 0]), plan.spacing_px)
    assert x[TINY.grid_rows - 1, 0] == pytest.approx(140 - plan.spacing_px / 2)
    # every added row is seeded at the entry edge; after drifting k steps the previous one is
    # exactly one spacing behind it
    assert np.allclose(x[TINY.grid_rows :], x[TINY.grid_rows - 1, 0])
    drifted = x[TINY.grid_rows - 1, 0] - k * drift
    assert drifted == pytest.approx(x[TINY.grid_rows - 2, 0])


def test_spacing_is_clipped_to_the_roi_and_roi_mode() -> None:
    fast = make_plan(
        TINY.with_(row_spacing="drift"), (40, 10, 100, 100), "right", np.arange(24), drift_px=50.0
    )
    assert fast.spacing_px == pytest.approx(100 / TINY.grid_rows)
    roi = make_plan(TINY.with_(row_spacing="roi"), (40, 10, 100, 80), "top", np.arange(24), 1.0)
    assert roi.spacing_px == pytest.approx(80 / TINY.grid_rows)
    inside = roi.query_xy
    assert (inside[..., 0] > 40).all() and (inside[..., 0] < 140).all()
    assert (inside[..., 1] > 10).all() and (inside[..., 1] < 90).all()


@pytest.mark.parametrize("edge", ["right", "left", "top", "bottom"])
def test_rows_are_parallel_to_the_entry_edge(edge: str) -> None:
    pts = row_positions((10, 20, 60, 40), edge, 4, np.array([1.0, 5.0]))
    const = 0 if edge in ("right", "left") else 1
    assert np.allclose(pts[:, :, const], pts[:, :1, const])  # one coordinate fixed per row
    expect = {"right": 70 - 1, "left": 10 + 1, "top": 20 + 1, "bottom": 60 - 1}[edge]
    assert pts[0, 0, const] == pytest.approx(expect)


def test_bad_config_is_refused() -> None:
    with pytest.raises(GmvhError, match="unknown backend"):
        TINY.with_(backend="sift").validate()
    with pytest.raises(GmvhError, match="do not fit"):
        TINY.with_(extra_rows=10).validate()
    with pytest.raises(GmvhError, match=r"grid rows \(--grid R,N\) 0, steps 0: must be at"):
        TINY.with_(grid_rows=0, steps=0).validate()


def test_measured_inflow_matches_the_known_drift() -> None:
    frames = [f[..., 0] for f in cut_frames(8, cut=99, seed=4)]  # texture moving 1 px/frame left
    roi = (40, 10, 100, 100)
    assert measure_drift(frames[0], frames[4], roi, "right", 4, 4) == pytest.approx(1.0, abs=0.05)
    assert measure_drift(frames[0], frames[4], roi, "left", 4, 4) == pytest.approx(-1.0, abs=0.05)


def test_a_phase_too_short_says_what_fixes_it(clip) -> None:  # type: ignore[no-untyped-def]
    """An ingested recording whose detected phase came out short was told to "ingest a longer
    part of it", though it was ingested whole: the fix is to give the phase."""
    from dataclasses import replace as with_

    from gmvh_core.tracking.grid import tracked_frames

    long = TrackConfig(steps=10_000)
    with pytest.raises(GmvhError, match="simulate more --frames"):
        tracked_frames(clip, long)
    detected = "--phase-start-s A --phase-end-s B --overwrite"
    part = {"phase_detected": True, "source_frames": [30, 90], "video": {"frames": 20_000}}
    for ingest, fix in (({"phase_detected": True}, detected),
                        ({"phase_detected": False}, "ingest a longer part"),
                        (part, "a part of a recording, its phase detected"),
                        ({**part, "video": {"frames": 90}}, "a recording of 90 frames in all: "
                         "record a longer drag, or at a higher frame rate"),
                        ("yes", "simulate more --frames")):  # fmt: skip
        meta = with_(clip.meta, extra={**clip.meta.extra, "ingest": ingest})
        with pytest.raises(GmvhError, match=fix):
            tracked_frames(with_(clip, meta=meta), long)
