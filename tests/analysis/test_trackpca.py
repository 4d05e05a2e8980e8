"""The tracks' principal components (trackpca.py): fit, projection, file round trip, errors."""

import numpy as np
import pytest

from gmvh_core.analysis.controls import pca_fit_project
from gmvh_core.analysis.trackpca import TrackBasis, pca_basis
from gmvh_core.errors import GmvhError


def _inputs(n: int = 40, seed: int = 0) -> np.ndarray:
    """Model-like inputs [n, C, T, R, N] with two strong directions plus noise."""
    rng = np.random.default_rng(seed)
    shape = (3, 5, 4, 6)
    d = int(np.prod(shape))
    dirs = rng.normal(size=(2, d))
    coef = rng.normal(size=(n, 2)) * np.array([5.0, 2.0])
    x = coef @ dirs + 0.1 * rng.normal(size=(n, d))
    return x.reshape(n, *shape).astype(np.float32)


def test_chunked_pca_equals_one_block() -> None:
    flat = _inputs().reshape(40, -1)
    m1, c1 = pca_basis(flat, 3, chunk=7)
    m2, c2 = pca_basis(flat, 3, chunk=10**6)
    np.testing.assert_allclose(m1, m2, rtol=1e-6)
    np.testing.assert_allclose(np.abs(c1), np.abs(c2), rtol=1e-6, atol=1e-9)
    # the components are orthonormal
    np.testing.assert_allclose(c1.T @ c1, np.eye(3), atol=1e-6)


def test_basis_projects_like_the_pca_control_with_unit_scale(tmp_path) -> None:
    x = _inputs()
    basis = TrackBasis.fit(x[:30], 2)
    proj = basis.project(x)
    assert proj.shape == (40, 2)
    np.testing.assert_allclose(proj[:30].std(axis=0), 1.0, rtol=1e-5)
    control = pca_fit_project(x[:30].reshape(30, -1), x.reshape(40, -1), 2)
    for k in range(2):  # the same directions (up to sign) as control (a), rescaled
        r = np.corrcoef(proj[:, k], control[:, k])[0, 1]
        assert abs(r) == pytest.approx(1.0, abs=1e-5)
    back = TrackBasis.load(basis.save(tmp_path / "b.npz"))
    np.testing.assert_allclose(back.project(x), proj, rtol=1e-6)
    assert back.shape == x.shape[1:]


def test_basis_errors_name_the_problem(tmp_path) -> None:
    x = _inputs()
    basis = TrackBasis.fit(x, 2)
    with pytest.raises(GmvhError, match=r"do not fit the tracks basis"):
        basis.project(x[:, :, :4])
    with pytest.raises(GmvhError, match="at least 2 clips"):
        TrackBasis.fit(x[:1], 2)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(GmvhError, match="not a tracks basis file") as err:
        TrackBasis.load(bad)
    assert str(bad) in str(err.value)
    bad.write_text("junk")  # (numpy's message advised loading it with allow_pickle)
    with pytest.raises(GmvhError, match="not a tracks basis file") as err:
        TrackBasis.load(bad)
    assert "allow_pickle" not in str(err.value)
    with pytest.raises(GmvhError, match="not found"):
        TrackBasis.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "odd.npz", mean=np.zeros(5), comps=np.zeros((4, 2)), scale=np.ones(2),
             shape=np.array([5]))  # fmt: skip
    with pytest.raises(GmvhError, match="inconsistent"):
        TrackBasis.load(tmp_path / "odd.npz")


def test_pca_control_reuses_the_embedding_components() -> None:
    from gmvh_core.analysis.controls import tracks_pca
    from gmvh_core.analysis.embed import Embedding

    x = _inputs()
    splits = ["train"] * 30 + ["test"] * 10
    basis = TrackBasis.fit(x[:30], 4)
    emb = Embedding([f"m/c{i}" for i in range(40)], ["m"] * 40, splits,
                    np.zeros((40, 4), np.float32), np.zeros(40), np.zeros(40), x=x,
                    track_pcs=basis.project(x))  # fmt: skip
    fresh = tracks_pca(Embedding(**{**emb.__dict__, "track_pcs": None}), 4)
    reused = tracks_pca(emb, 4)
    z = [(v - v[:30].mean(0)) / v[:30].std(0) for v in (fresh, reused)]
    np.testing.assert_allclose(z[0], z[1], atol=1e-4)  # the same latents once z-scored
    # what it returns is the embedding's own components, not a second fit that agrees with them
    stored = np.random.default_rng(5).normal(size=(40, 4)).astype(np.float32)
    got = tracks_pca(Embedding(**{**emb.__dict__, "track_pcs": stored}), 4)
    np.testing.assert_array_equal(got, stored)
    # of another width they are not the control's: it is fit afresh
    other = tracks_pca(Embedding(**{**emb.__dict__, "track_pcs": stored[:, :3]}), 4)
    assert other.shape == (40, 4)
    np.testing.assert_allclose(other, fresh, atol=1e-5)


def test_visibility_control_reads_the_mask_alone() -> None:
    """(a') sees which points are alive when, and nothing of where they are."""
    from types import SimpleNamespace

    from gmvh_core.analysis.controls import visibility_pca

    rng = np.random.default_rng(1)
    x = _inputs()
    x[:, -1] = rng.random(x[:, -1].shape) < 0.7  # a mask channel
    splits = ["train"] * 30 + ["test"] * 10
    z = visibility_pca(SimpleNamespace(x=x, splits=splits), 2)  # type: ignore[arg-type]
    moved = x.copy()
    moved[:, :-1] = rng.normal(size=moved[:, :-1].shape)  # other positions, the same mask
    np.testing.assert_array_equal(z, visibility_pca(SimpleNamespace(x=moved, splits=splits), 2))  # type: ignore[arg-type]
    flat = x[:, -1].reshape(40, -1)
    np.testing.assert_allclose(z, pca_fit_project(flat[:30], flat, 2), rtol=1e-6)
    other = x.copy()
    other[:, -1] = rng.random(other[:, -1].shape) < 0.7  # another mask
    assert not np.allclose(z, visibility_pca(SimpleNamespace(x=other, splits=splits), 2))  # type: ignore[arg-type]


def test_first_step_control_reads_the_first_step_of_motion() -> None:
    """(c') read the seeding grid, the same for every clip (n/a in every report); a point not
    alive at the first step read its position as its move."""
    from types import SimpleNamespace

    from gmvh_core.analysis.controls import first_step_pca

    rng = np.random.default_rng(2)
    x = _inputs()
    x[:, -1] = 1.0
    x[:, :-1, 0] = x[:1, :-1, 0]  # the first step: one grid for every clip
    splits = ["train"] * 30 + ["test"] * 10
    z = first_step_pca(SimpleNamespace(x=x, splits=splits), 2)  # type: ignore[arg-type]
    assert z.std(axis=0).min() > 0  # (the first step alone: 0)
    hidden = x.copy()
    hidden[:, :, 0, 0, 0] = 0.0  # one point not alive at the first step (its entries 0)
    hidden[:, :-1, 1, 0, 0] = rng.normal(size=hidden[:, :-1, 1, 0, 0].shape)  # anywhere next
    clean = hidden.copy()
    clean[:, :-1, 1, 0, 0] = 0.0
    np.testing.assert_allclose(
        first_step_pca(SimpleNamespace(x=hidden, splits=splits), 2),  # type: ignore[arg-type]
        first_step_pca(SimpleNamespace(x=clean, splits=splits), 2),  # type: ignore[arg-type]
        atol=1e-5,
    )
