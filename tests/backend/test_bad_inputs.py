"""The catalogue of bad inputs an analyst will feed the command line, and what each must give.

Every case runs ``georay <command> ... --progress json`` in-process on copies of real data
(the Pleiades pair) and small rasters made here, and asserts: exit code 2, the last JSON event
is ``error`` with a message naming the file or parameter, no output or temporary file is
left behind, and every input file is byte-identical afterwards.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from georay.cli import main

PAIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "pleiades-reunion-pair"
RPC_FILES = PAIR.parent / "rpc-files"
SECONDS = 30.0  # a refusal is quick; the early ones take a second or two (checked in test_early_refusals)


def _write_raster(path, data, epsg=32740, x0=341000.0, y0=7660000.0, res=1.0, rpc=None):
    import rasterio
    from rasterio.transform import from_origin

    data = np.asarray(data, dtype=np.float32)
    data = data[None] if data.ndim == 2 else data
    profile = dict(driver="GTiff", width=data.shape[2], height=data.shape[1], count=data.shape[0], dtype="float32",
                   nodata=-9999.0)
    if rpc is None:
        profile.update(crs=f"EPSG:{epsg}", transform=from_origin(x0, y0, res, res))
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(data)
        if rpc is not None:
            ds.update_tags(ns="RPC", **rpc.to_gdal_dict())
    return path


def _garbage_las(path):
    rng = np.random.default_rng(1)
    path.write_bytes(b"LASF" + rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return path


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A folder of inputs: the real pair, a DSM, a σ on another grid, control points, odd files."""
    from dataclasses import replace

    from georay.camera.rpc_readers import load_rpc

    d = tmp_path_factory.mktemp("inputs")
    for name in ("img_01.tif", "img_02.tif", "rpc_01.xml"):
        shutil.copy(PAIR / name, d / name)
        os.chmod(d / name, 0o644)
    yy, xx = np.mgrid[0:64, 0:64]
    _write_raster(d / "dsm.tif", 2300.0 + 0.1 * xx + 0.05 * yy)
    _write_raster(d / "sigma_other_grid.tif", np.ones((32, 32)), x0=341500.0)
    (d / "gcps.csv").write_text("id,x,y,height_m\ng1,341010.5,7659990.5,2301.0\ng2,341050.5,7659950.5,2306.0\n")
    (d / "gcps_off.csv").write_text("id,x,y,height_m\ng1,100.0,200.0,2301.0\n")
    (d / "notes.txt").write_text("not an image\n")
    (d / "model.safetensors").write_bytes(b"\x00garbage model file" * 10)
    _garbage_las(d / "garbage.las")
    rpc = load_rpc(d / "img_01.tif")
    _write_raster(d / "plain.tif", np.ones((64, 64)))  # a GeoTIFF without RPC
    far = replace(rpc, lon_off=rpc.lon_off + 10.0, _cache={})
    _write_raster(d / "far.tif", np.ones((64, 64)), rpc=far)
    (d / "aoi_outside.geojson").write_text(json.dumps({"type": "Polygon", "coordinates": [
        [[10.0, 10.0], [10.01, 10.0], [10.01, 10.01], [10.0, 10.01], [10.0, 10.0]]]}))
    os.link(d / "img_01.tif", d / "img_01_hardlink.tif")
    os.symlink(d / "img_02.tif", d / "img_02_symlink.tif")
    (d / "out").mkdir()
    (d / "scene_here").mkdir()
    (d / "scene_here" / "report.docx").write_text("someone's work")
    return d


# (id, argv with {d} for the input folder and {o} for the output folder, words the message must name)
R = "reconstruct --images {d}/img_01.tif {d}/img_02.tif"
OUT = "--out-dsm {o}/dsm.tif --out-sigma {o}/sigma.tif"
CASES = [
    # reconstruct
    ("one view", f"reconstruct --images {{d}}/img_01.tif {OUT}", ["two views"]),
    ("seven views", "reconstruct --images " + " ".join(["{d}/img_01.tif"] * 7) + f" {OUT}", ["at most 6"]),
    ("reference view out of range", f"{R} --reference-view 5 {OUT}", ["--reference-view"]),
    ("output is an input view", f"{R} --out-dsm {{d}}/img_01.tif --out-sigma {{o}}/sigma.tif", ["--out-dsm", "img_01.tif"]),
    ("output is a hard link to an input", f"{R} --out-dsm {{d}}/img_01_hardlink.tif --out-sigma {{o}}/s.tif",
     ["--out-dsm", "img_01"]),
    ("output is a symlink to an input", f"{R} --out-sigma {{d}}/img_02_symlink.tif --out-dsm {{o}}/d.tif",
     ["--out-sigma", "img_02"]),
    ("dsm and sigma one file", f"{R} --out-dsm {{o}}/x.tif --out-sigma {{o}}/x.tif", ["--out-dsm", "--out-sigma"]),
    ("resolution not a number", f"{R} --resolution abc {OUT}", ["--resolution"]),
    ("resolution infinite", f"{R} --resolution inf {OUT}", ["--resolution"]),
    ("resolution zero", f"{R} --resolution 0 {OUT}", ["--resolution"]),
    ("resolution negative", f"{R} --resolution -1 {OUT}", ["--resolution"]),
    ("resolution far coarser than the GSD", f"{R} --resolution 1000 {OUT}", ["--resolution"]),
    ("unknown estimator", f"{R} --estimator magic {OUT}", ["--estimator"]),
    ("unknown vertical datum", f"{R} --vertical-datum mars {OUT}", ["--vertical-datum"]),
    ("missing image", f"reconstruct --images {{d}}/img_01.tif {{d}}/nothere.tif {OUT}", ["nothere.tif"]),
    ("image without RPC", f"reconstruct --images {{d}}/img_01.tif {{d}}/plain.tif {OUT}", ["plain.tif"]),
    ("text file as image", f"reconstruct --images {{d}}/img_01.tif {{d}}/notes.txt {OUT}", ["notes.txt"]),
    ("views far apart", f"reconstruct --images {{d}}/img_01.tif {{d}}/far.tif {OUT}", ["overlap"]),
    ("aoi outside the views", f"{R} --aoi 10,10,10.01,10.01 {OUT}", ["--aoi"]),
    ("aoi malformed", f"{R} --aoi 1,2,3 {OUT}", ["--aoi"]),
    ("aoi file outside the views", f"{R} --aoi-file {{d}}/aoi_outside.geojson {OUT}", ["--aoi"]),
    ("aoi file missing", f"{R} --aoi-file {{d}}/nothere.geojson {OUT}", ["nothere.geojson"]),
    ("model file missing", f"{R} --model {{d}}/nothere.safetensors {OUT}", ["nothere.safetensors"]),
    ("model file garbage", f"{R} --model {{d}}/model.safetensors {OUT}", ["model.safetensors"]),
    ("output folder missing", f"{R} --out-dsm {{o}}/no/dsm.tif --out-sigma {{o}}/sigma.tif", ["folder"]),
    ("window too small", f"{R} --window 8 {OUT}", ["--window"]),
    ("band the image lacks", f"{R} --band 3 {OUT}", ["--band"]),
    ("unknown option", f"{R} --resolutoin 1 {OUT}", ["--resolutoin"]),
    ("missing required output", f"{R} --out-dsm {{o}}/dsm.tif", ["--out-sigma"]),
    # control
    ("control points file missing", "control --dsm {d}/dsm.tif --gcps {d}/nothere.csv --height-field height_m "
     "--out {o}/c.tif", ["nothere.csv"]),
    ("control height field wrong", "control --dsm {d}/dsm.tif --gcps {d}/gcps.csv --height-field elev "
     "--gcps-crs EPSG:32740 --out {o}/c.tif", ["elev"]),
    ("control output is its DSM", "control --dsm {d}/dsm.tif --gcps {d}/gcps.csv --height-field height_m "
     "--out {d}/dsm.tif", ["--out", "dsm.tif"]),
    ("control report is its points", "control --dsm {d}/dsm.tif --gcps {d}/gcps.csv --height-field height_m "
     "--out {o}/c.tif --report {d}/gcps.csv", ["--report", "gcps.csv"]),
    ("control DSM not a raster", "control --dsm {d}/notes.txt --gcps {d}/gcps.csv --height-field height_m "
     "--out {o}/c.tif", ["notes.txt"]),
    ("control affine with two points", "control --dsm {d}/dsm.tif --gcps {d}/gcps.csv --height-field height_m "
     "--gcps-crs EPSG:32740 --mode affine --out {o}/c.tif", ["affine"]),
    ("control points off the DSM", "control --dsm {d}/dsm.tif --gcps {d}/gcps_off.csv --height-field height_m "
     "--gcps-crs EPSG:32740 --out {o}/c.tif", ["gcps_off.csv", "off the DSM"]),
    ("control mode unknown", "control --dsm {d}/dsm.tif --gcps {d}/gcps.csv --height-field height_m "
     "--mode spline --out {o}/c.tif", ["--mode"]),
    # score
    ("score garbage LAS", "score --dsm {d}/dsm.tif --reference {d}/garbage.las --reference-crs EPSG:32740 "
     "--out-json {o}/s.json", ["garbage.las"]),
    ("score output is the reference", "score --dsm {d}/dsm.tif --reference {d}/img_01.tif "
     "--out-json {d}/img_01.tif", ["--out-json", "img_01.tif"]),
    ("score reference missing", "score --dsm {d}/dsm.tif --reference {d}/nothere.laz --out-json {o}/s.json",
     ["nothere.laz"]),
    ("score sigma on another grid", "score --dsm {d}/dsm.tif --sigma {d}/sigma_other_grid.tif "
     "--reference {d}/dsm.tif --out-json {o}/s.json", ["sigma_other_grid.tif"]),
    ("score without output", "score --dsm {d}/dsm.tif --reference {d}/dsm.tif", ["--out-json"]),
    # gauge, geometry
    ("gauge grid too coarse", "gauge --images {d}/img_01.tif {d}/img_02.tif --grid 2", ["--grid"]),
    ("gauge missing image", "gauge --images {d}/nothere.tif", ["nothere.tif"]),
    ("gauge output is an image", "gauge --images {d}/img_01.tif --out-json {d}/img_01.tif", ["--out-json", "img_01"]),
    ("geometry missing image", "geometry --images {d}/img_01.tif {d}/nothere.tif", ["nothere.tif"]),
    ("geometry output is an image", "geometry --images {d}/img_01.tif {d}/img_02.tif --out-json {d}/img_02.tif",
     ["--out-json", "img_02"]),
    ("geometry unsupported RPC file", "geometry --images {d}/img_01.tif " + str(RPC_FILES / "rpc_unsupported.xml"),
     ["rpc_unsupported.xml"]),
    # synth
    ("synth unknown tier", "synth --tier L9 --seed 1 --out {o}/scene", ["--tier"]),
    ("synth out is a file", "synth --tier L1 --seed 1 --size 128 --out {d}/notes.txt", ["--out", "notes.txt"]),
    ("synth out holds other files", "synth --tier L1 --seed 1 --size 128 --out {d}/scene_here", ["--out"]),
    ("synth seed not a number", "synth --tier L1 --seed one --out {o}/scene", ["--seed"]),
]


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


def _events(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_refused_cleanly(case, inputs, tmp_path, capsys):
    _, argv, words = case
    out = tmp_path / "out"
    out.mkdir()
    args = argv.format(d=inputs, o=out).split() + ["--progress", "json"]
    before = _snapshot(inputs)
    t0 = time.monotonic()
    code = main(args)
    seconds = time.monotonic() - t0
    events = _events(capsys.readouterr().out)
    assert code == 2, f"exit code {code}; events: {events[-3:]}"
    assert events and events[-1]["event"] == "error", f"last event is not an error: {events[-3:]}"
    message = events[-1]["message"]
    for word in words:
        assert word.lower() in message.lower(), f"{word!r} not named in: {message}"
    assert "Traceback" not in message
    assert _snapshot(inputs) == before, "an input file changed, or a file was left beside the inputs"
    assert list(out.iterdir()) == [], f"left in the output folder: {list(out.iterdir())}"
    assert seconds < SECONDS, f"refused only after {seconds:.1f} s"


@pytest.mark.parametrize("argv", [f"{R} --resolution -1 {OUT}", f"{R} --aoi 10,10,10.01,10.01 {OUT}",
                                  f"{R} --reference-view 4 {OUT}"])
def test_early_refusals_take_seconds(argv, inputs, tmp_path):
    """Checks that need only the arguments and the RPCs run before any pixel is read or the model loads."""
    import subprocess
    import sys

    out = tmp_path / "out"
    out.mkdir()
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "georay", *argv.format(d=inputs, o=out).split(), "--progress", "json"],
                          capture_output=True, text=True, timeout=120)
    seconds = time.monotonic() - t0
    assert done.returncode == 2
    assert _events(done.stdout)[-1]["event"] == "error"
    assert seconds < 6.0, f"refused after {seconds:.1f} s (budget: interpreter start, imports, RPC reads)"


def test_catalogue_is_broad():
    commands = {c[1].split()[0] for c in CASES}
    assert len(CASES) >= 30 and {"reconstruct", "control", "score", "gauge", "geometry", "synth"} <= commands


def test_garbage_las_header_is_checked_before_reading(tmp_path):
    """A header that claims more points than the file holds is refused from the header alone."""
    from georay.errors import BadInput
    from georay.evaluation.point_cloud import check_las_header

    h = bytearray(227)
    h[0:4] = b"LASF"
    h[24:26] = bytes([1, 2])
    struct.pack_into("<HIIBHI", h, 94, 227, 227, 0, 0, 20, 4_000_000_000)
    path = tmp_path / "big.las"
    path.write_bytes(bytes(h) + bytes(2000))
    with pytest.raises(BadInput, match="big.las"):
        check_las_header(path)
