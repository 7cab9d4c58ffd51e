"""No output overwrites an input: georay.file_safety's rule, and every command refusing by it.

An output that names an input (the same path, a hard link, a symbolic link), a file that
belongs to it (an RPC sidecar) or another output ends in exit code 2 with an ``error`` event
naming both options, and the input is left byte for byte as it was.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from georay.camera.rpc_readers import load_rpc, write_rpb
from georay.cli import main
from georay.file_safety import companions, output_conflict

from .conftest import PAIR
from .test_control import write_geojson
from .test_score import X0, Y0, grid_coords, surface, write_raster

LINKS = ("same path", "hard link", "symbolic link")


def _alias(path: Path, how: str) -> str:
    """``path`` itself, or a new hard or symbolic link to it."""
    if how == "same path":
        return str(path)
    alias = path.with_name(f"alias_{how.replace(' ', '_')}{path.suffix}")
    (os.link if how == "hard link" else os.symlink)(path, alias)
    return str(alias)


def _digest(paths) -> dict:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


def _refused(argv: list[str], protected, *needles) -> str:
    """Run ``georay argv`` expecting a BadInput that names ``needles``; ``protected`` files stay as they were."""
    before = _digest(protected)
    out = io.StringIO()
    with redirect_stdout(out):
        code = main([*argv, "--progress", "json"])
    events = [json.loads(line) for line in out.getvalue().splitlines() if line.strip()]
    assert code == 2 and events[-1]["event"] == "error" and events[-1]["kind"] == "BadInput", events[-1:]
    for needle in needles:
        assert needle in events[-1]["message"], events[-1]["message"]
    assert _digest(protected) == before
    return events[-1]["message"]


# --- the rule --------------------------------------------------------------------------------

def test_output_conflict_sees_paths_links_companions_and_other_outputs(tmp_path):
    image = tmp_path / "view.tif"
    image.write_bytes(b"pixels")
    (tmp_path / "view.RPB").write_text("rpc")
    os.link(image, tmp_path / "hard.tif")
    os.symlink(image, tmp_path / "soft.tif")
    inputs = {"--images": [str(image)]}
    assert output_conflict({"--out": str(tmp_path / "new.tif")}, inputs, ("--images",)) is None
    for alias in ("view.tif", "hard.tif", "soft.tif", "sub/../view.tif"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        message = output_conflict({"--out-dsm": str(tmp_path / alias)}, inputs)
        assert message and "--out-dsm" in message and "--images" in message and "overwritten" in message
    assert companions(image) == [tmp_path / "view.RPB"]
    assert "belongs to --images" in output_conflict({"--out": str(tmp_path / "view.RPB")}, inputs, ("--images",))
    assert output_conflict({"--out": str(tmp_path / "view.RPB")}, inputs) is None  # companions only where asked
    both = {"--out-dsm": str(tmp_path / "a.tif"), "--out-sigma": str(tmp_path / "a.tif")}
    assert "--out-sigma" in output_conflict(both, inputs) and "--out-dsm" in output_conflict(both, inputs)
    assert output_conflict({"--out": None, "--report": ""}, {"--dsm": None}) is None


# --- every command ---------------------------------------------------------------------------

@pytest.fixture()
def views(tmp_path):
    """Copies of the Pleiades pair (RPCs in their tags), one with an .RPB sidecar beside it."""
    copies = [Path(shutil.copy(PAIR / name, tmp_path / name)) for name in ("img_01.tif", "img_02.tif")]
    write_rpb(load_rpc(copies[1]), tmp_path / "img_02.RPB")
    return copies


@pytest.mark.parametrize("how", LINKS)
def test_reconstruct_refuses_an_output_that_is_a_view(tmp_path, views, how):
    out = _alias(views[0], how)
    _refused(["reconstruct", "--images", *map(str, views), "--out-dsm", out, "--out-sigma", str(tmp_path / "s.tif")],
             views, "--out-dsm", "--images")
    assert not (tmp_path / "s.tif").exists()


def test_reconstruct_refuses_an_output_on_a_views_rpc_sidecar_or_the_other_output(tmp_path, views):
    rpb = tmp_path / "img_02.RPB"
    _refused(["reconstruct", "--images", *map(str, views), "--out-dsm", str(tmp_path / "d.tif"),
              "--out-sigma", str(rpb)], [*views, rpb], "--out-sigma", "img_02.RPB", "belongs to --images")
    (tmp_path / "d.tif").write_bytes(b"old")
    os.link(tmp_path / "d.tif", tmp_path / "d_link.tif")
    _refused(["reconstruct", "--images", *map(str, views), "--out-dsm", str(tmp_path / "d.tif"),
              "--out-sigma", str(tmp_path / "d_link.tif")], [tmp_path / "d.tif"], "--out-sigma", "--out-dsm")


@pytest.fixture()
def dsm_files(tmp_path):
    from georay.camera.geodesy import utm_to_lonlat

    cols, rows = grid_coords()
    truth = surface(cols, rows)
    dsm = Path(write_raster(tmp_path / "dsm.tif", truth))
    sigma = Path(write_raster(tmp_path / "sigma.tif", np.ones_like(truth)))
    reference = Path(write_raster(tmp_path / "ref.tif", truth + 1.0))
    lon, lat = utm_to_lonlat(X0 + np.array([10.5, 50.5, 20.5]), Y0 - np.array([10.5, 20.5, 50.5]), 32740)
    gcps = Path(write_geojson(tmp_path / "gcps.geojson", lon, lat, [100.0, 101.0, 102.0]))
    return dsm, sigma, reference, gcps


@pytest.mark.parametrize("how", LINKS)
def test_control_refuses_an_output_that_is_its_dsm_or_its_points(tmp_path, dsm_files, how):
    dsm, _, _, gcps = dsm_files
    base = ["control", "--dsm", str(dsm), "--gcps", str(gcps), "--height-field", "h"]
    _refused([*base, "--out", _alias(dsm, how)], [dsm, gcps], "--out", "--dsm")
    _refused([*base, "--out", str(tmp_path / "c.tif"), "--report", str(gcps)], [dsm, gcps], "--report", "--gcps")
    assert not (tmp_path / "c.tif").exists()


@pytest.mark.parametrize("how", LINKS)
def test_score_refuses_an_output_that_is_one_of_its_inputs(tmp_path, dsm_files, how):
    dsm, sigma, reference, _ = dsm_files
    base = ["score", "--dsm", str(dsm), "--sigma", str(sigma), "--reference", str(reference)]
    protected = [dsm, sigma, reference]
    _refused([*base, "--out-json", str(tmp_path / "m.json"), "--out-error", _alias(dsm, how)], protected,
             "--out-error", "--dsm")
    _refused([*base, "--out-json", str(reference)], protected, "--out-json", "--reference")
    _refused([*base, "--out-json", str(tmp_path / "m.json"), "--out-html", str(sigma)], protected, "--out-html", "--sigma")
    assert not (tmp_path / "m.json").exists()


def test_score_with_tiles_refuses_an_output_that_is_the_list_or_a_tile(tmp_path, dsm_files):
    dsm, _, reference, _ = dsm_files
    tiles = tmp_path / "tiles.csv"
    tiles.write_text(f"dsm,sigma,reference,method,tile\n{dsm.name},,{reference.name},m,t\n")
    _refused(["score", "--tiles", str(tiles), "--out-json", str(tiles)], [tiles], "--out-json", "--tiles")
    _refused(["score", "--tiles", str(tiles), "--out-json", str(tmp_path / "j.json"), "--out-html", str(dsm)],
             [dsm], "--out-html", "--tiles dsm")


@pytest.mark.parametrize("how", LINKS)
def test_gauge_refuses_a_report_on_an_image(views, how):
    _refused(["gauge", "--images", *map(str, views), "--out-json", _alias(views[1], how)], views, "--out-json", "--images")


def test_synth_refuses_a_file_and_a_folder_of_other_files_but_rewrites_a_scene(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("my notes")
    _refused(["synth", "--tier", "L1", "--seed", "3", "--size", "64", "--out", str(target)], [target], "is a file")
    folder = tmp_path / "project"
    folder.mkdir()
    (folder / "view_0.tif").write_bytes(b"someone's image")
    (folder / "dsm.tif").write_bytes(b"someone's DSM")
    message = _refused(["synth", "--tier", "L1", "--seed", "3", "--size", "64", "--out", str(folder)],
                       [folder / "view_0.tif", folder / "dsm.tif"], "not a GeoRay scene", "dsm.tif")
    assert "view_0.tif" not in message
    (tmp_path / "tiles" / "L1_3").mkdir(parents=True)
    (tmp_path / "tiles" / "L1_3" / "notes.txt").write_text("mine")
    _refused(["synth-dataset", "--tier", "L1", "--seeds", "3", "--size", "64", "--out", str(tmp_path / "tiles")],
             [tmp_path / "tiles" / "L1_3" / "notes.txt"], "L1_3", "not a GeoRay scene")
    scene = tmp_path / "scene"
    for _ in range(2):  # a folder holding a previous scene is rewritten
        with redirect_stdout(io.StringIO()):
            assert main(["synth", "--tier", "L1", "--seed", "3", "--size", "64", "--views", "2", "--out", str(scene),
                         "--progress", "quiet"]) == 0


def test_train_refuses_an_output_folder_that_is_its_configuration(tmp_path):
    config = tmp_path / "train.json"
    config.write_text(json.dumps({"data": [str(tmp_path)], "steps": 1}))
    _refused(["train", "--config", str(config), "--out", str(config)], [config], "--out", "is a file")
    latest = tmp_path / "run" / "latest.json"
    latest.parent.mkdir()
    latest.write_text(json.dumps({"data": [str(tmp_path)], "steps": 1}))
    _refused(["train", "--config", str(latest), "--out", str(latest.parent)], [latest], "--config", "latest.json")
