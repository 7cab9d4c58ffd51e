"""``georay reconstruct --references all``: every view as the reference, the passes merged by inverse variance."""

import json

import numpy as np
import pytest
import rasterio

from georay.cli import main
from georay.reconstruct.references import MIN_SIGMA_M, merge_cells

from .conftest import PAIR

IMAGES = [str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif")]
AOI = "55.6497,-21.2310,55.6507,-21.2301"  # about 100 x 100 m in the middle of the pair


def test_merge_takes_the_surest_pass_and_sigma_holds_the_disagreement():
    heights = np.stack([np.array([10.0, 5.0, np.nan, 7.0, 4.0]), np.array([13.0, np.nan, np.nan, 7.0, 6.0])])
    sigmas = np.stack([np.array([1.0, 2.0, 1.0, 0.01, 3.0]), np.array([2.0, 1.0, 1.0, 0.01, 3.0])])
    gains = np.stack([np.array([0.4, 0.2, 0.1, 0.3, 0.6]), np.array([0.1, 0.9, 0.1, 0.5, 0.7])])
    h, s, g = merge_cells(heights, sigmas, gains)
    # cell 0: the first pass is surer, so H = 10 and its gain; w = 1 and 1/4, σ² = (1·1 + 0.25·(4 + 9)) / 1.25
    assert (h[0], g[0]) == (10.0, 0.4)
    assert s[0] == pytest.approx(np.sqrt(4.25 / 1.25))
    # cell 1: only the first pass has a height (the second's σ alone is not a height), so the merge is that pass
    assert (h[1], s[1], g[1]) == (5.0, 2.0, 0.2)
    # cell 2: no pass has a height
    assert np.isnan(h[2]) and np.isnan(s[2]) and np.isnan(g[2])
    # cell 3: σ below the floor weighs as the floor; the passes agree, so σ is theirs
    assert h[3] == 7.0 and s[3] == pytest.approx(0.01)
    assert MIN_SIGMA_M > 0.01
    # cell 4: a tie goes to the first pass (the job's own reference)
    assert (h[4], g[4]) == (4.0, 0.6) and s[4] == pytest.approx(np.sqrt(9.0 + 2.0))


def test_merge_is_equivariant_to_a_vertical_shift():
    rng = np.random.default_rng(3)
    heights = rng.normal(300.0, 20.0, (3, 50))
    heights[rng.random((3, 50)) < 0.2] = np.nan
    sigmas = rng.uniform(0.1, 5.0, (3, 50))
    h, s, _ = merge_cells(heights, sigmas)
    h2, s2, _ = merge_cells(heights + 123.25, sigmas)
    ok = np.isfinite(h)
    assert np.array_equal(ok, np.isfinite(h2))
    np.testing.assert_allclose(h2[ok] - h[ok], 123.25, atol=1e-9)
    np.testing.assert_allclose(s2[ok], s[ok], atol=1e-9)
    # it is one of the passes' heights, and σ is at least the chosen pass's
    assert np.all(np.nanmin(np.abs(heights - h), axis=0)[ok] == 0.0)
    chosen = np.nanargmin(np.where(np.isfinite(heights), sigmas, np.nan), axis=0)
    assert np.all(s[ok] >= np.take_along_axis(sigmas, chosen[None], 0)[0][ok] - 1e-12)


def _reconstruct(out, *extra):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["reconstruct", "--images", *IMAGES, "--aoi", AOI, "--estimator", "sweep",
                     "--out-dsm", str(out / "dsm.tif"), "--out-sigma", str(out / "sigma.tif"), "--progress", "json",
                     *extra])
    events = [json.loads(line) for line in buf.getvalue().splitlines()]
    return code, events


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The pair reconstructed with its first view as the reference, and with both views in turn, merged."""
    runs = {}
    for name, extra in (("first", []), ("all", ["--references", "all"])):
        out = tmp_path_factory.mktemp(name)
        code, events = _reconstruct(out, *extra)
        assert code == 0, events[-1]
        runs[name] = (out, events)
    return runs


def _read(path):
    with rasterio.open(path) as ds:
        return ds.read(1, masked=True).filled(np.nan).astype(float), ds.transform, ds.tags()


def test_every_reference_merges_the_passes_on_the_first_grid(both):
    out, events = both["all"]
    res = events[-1]["outputs"]
    assert [p["image"] for p in res["references"]] == IMAGES
    assert sorted(p.name for p in out.iterdir()) == ["dsm.tif", "sigma.tif"]  # the passes' files are gone
    fr = [e["fraction"] for e in events if e["event"] == "progress"]
    assert fr == sorted(fr) and fr[-1] == 1.0
    h, transform, tags = _read(out / "dsm.tif")
    s, _, _ = _read(out / "sigma.tif")
    assert tags["GEORAY_PRODUCT"] == "DSM" and tags["GEORAY_SIGMA_FILE"] == "sigma.tif"
    assert tags["GEORAY_REFERENCES"] == "img_01.tif, img_02.tif"
    job = json.loads(tags["GEORAY_JOB"])
    assert job["references"] == "all" and job["out_dsm"] == str(out / "dsm.tif")  # the job asked, not a pass's
    h1, t1, _ = _read(both["first"][0] / "dsm.tif")
    assert transform == t1 and h.shape == h1.shape  # the first reference's grid
    # the first pass is the single-reference run; the merge covers at least what it covers
    assert np.isfinite(h).sum() >= np.isfinite(h1).sum()
    assert res["coverage"] >= both["first"][1][-1]["outputs"]["coverage"] - 1e-9
    # where the first reference alone has a height, the merge lies within a few σ of it
    ok = np.isfinite(h) & np.isfinite(h1)
    assert np.median(np.abs(h[ok] - h1[ok]) / s[ok]) < 1.0
    assert np.all(s[np.isfinite(h)] > 0)


def test_a_reference_that_cannot_run_is_left_out_and_the_first_is_kept_exactly(both, tmp_path):
    from georay.errors import BadInput
    from georay.progress import Reporter
    from georay.reconstruct.job import ReconstructJob
    from georay.reconstruct.pipeline import reconstruct_pass
    from georay.reconstruct.references import reconstruct_every_reference

    def flaky(job, reporter, layout):
        if job.reference_view == 1:
            raise BadInput("the views do not match anywhere")
        return reconstruct_pass(job, reporter, layout)

    job = ReconstructJob(images=IMAGES, out_dsm=str(tmp_path / "dsm.tif"), out_sigma=str(tmp_path / "sigma.tif"),
                         aoi=AOI, estimator="sweep", references="all")
    res = reconstruct_every_reference(job, Reporter("quiet"), flaky)
    assert [p["image"] for p in res["references"]] == IMAGES[:1]
    assert any("img_02.tif left out of the merge: the views do not match anywhere" in w for w in res["warnings"])
    # a merge of one pass is that pass, to the bit
    h, _, tags = _read(tmp_path / "dsm.tif")
    h1, _, _ = _read(both["first"][0] / "dsm.tif")
    s, _, _ = _read(tmp_path / "sigma.tif")
    s1, _, _ = _read(both["first"][0] / "sigma.tif")
    np.testing.assert_array_equal(h, h1)
    np.testing.assert_array_equal(s, s1)
    assert tags["GEORAY_REFERENCES"] == "img_01.tif"

    def failing_first(job, reporter, layout):
        raise BadInput("no output cell got a height")

    with pytest.raises(BadInput, match="no output cell"):
        reconstruct_every_reference(job, Reporter("quiet"), failing_first)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dsm.tif", "sigma.tif"]  # no pass file is left


def test_an_unknown_references_mode_is_refused(tmp_path):
    from georay.errors import BadInput
    from georay.reconstruct.job import ReconstructJob, check_job

    job = ReconstructJob(images=IMAGES, out_dsm=str(tmp_path / "d.tif"), out_sigma=str(tmp_path / "s.tif"),
                         references="some", estimator="sweep")
    with pytest.raises(BadInput, match="--references 'some': choose one or all"):
        check_job(job)
    assert list(tmp_path.iterdir()) == []
