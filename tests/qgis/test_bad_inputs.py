"""The QGIS half of the bad-input catalogue (tests/backend/test_bad_inputs.py), through processing.run.

Each case must end in a QgsProcessingException whose message names the file or parameter,
with no Python traceback in anything the algorithm told the log panel, no output file, and
every input byte-identical. Refusals come from the dialog-side checks or from the backend's
own ``error`` event, passed through unchanged.
"""

import hashlib
import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from .conftest import PLEIADES, make_raster, require_backend, surface


class LogPanel:
    """A feedback that keeps every line the algorithm shows the user."""

    def __new__(cls):
        from qgis.core import QgsProcessingFeedback

        class Recorder(QgsProcessingFeedback):
            def __init__(self):
                super().__init__()
                self.lines = []

            def pushInfo(self, text):  # noqa: N802 (QGIS' names)
                self.lines.append(text)

            def pushWarning(self, text):  # noqa: N802
                self.lines.append(text)

            def reportError(self, text, fatal=False):  # noqa: N802
                self.lines.append(text)

            def pushConsoleInfo(self, text):  # noqa: N802
                self.lines.append(text)

            def pushDebugInfo(self, text):  # noqa: N802
                self.lines.append(text)

        return Recorder()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from osgeo import gdal

    d = tmp_path_factory.mktemp("bad_inputs")
    for name in ("img_01.tif", "img_02.tif"):
        shutil.copy(PLEIADES / name, d / name)
        os.chmod(d / name, 0o644)
    z = surface(48)
    make_raster(d / "dsm.tif", z)
    make_raster(d / "sigma_other_grid.tif", np.ones((20, 20)), origin=(500100.0, 4000000.0))
    make_raster(d / "plain.tif", np.ones((32, 32)))
    far = gdal.Open(str(d / "img_02.tif")).GetMetadata("RPC")
    far["LONG_OFF"] = str(float(far["LONG_OFF"]) + 10.0)
    make_raster(d / "far.tif", np.ones((64, 64)), rpc=far)
    (d / "gcps.geojson").write_text(json.dumps({
        "type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32631"}},
        "features": [{"type": "Feature", "properties": {"id": f"g{i}", "height_m": 104.0 + i},
                      "geometry": {"type": "Point", "coordinates": [500010.5 + 20 * i, 3999990.5 - 20 * i]}}
                     for i in range(2)]}))
    (d / "model.safetensors").write_bytes(b"\x00not a model" * 20)
    rng = np.random.default_rng(1)
    (d / "garbage.las").write_bytes(b"LASF" + rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return d


def _snapshot(folder):
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def _views(d):
    return [str(d / "img_01.tif"), str(d / "img_02.tif")]


CASES = [
    ("one view", "reconstruct", lambda d, o: {"VIEWS": [str(d / "img_01.tif")], "OUTPUT_DSM": f"{o}/d.tif",
                                              "OUTPUT_SIGMA": f"{o}/s.tif"}, ["two"]),
    ("view without RPC", "reconstruct", lambda d, o: {"VIEWS": [str(d / "img_01.tif"), str(d / "plain.tif")],
                                                      "OUTPUT_DSM": f"{o}/d.tif", "OUTPUT_SIGMA": f"{o}/s.tif"},
     ["plain.tif", "RPC"]),
    ("views far apart", "reconstruct", lambda d, o: {"VIEWS": [str(d / "img_01.tif"), str(d / "far.tif")],
                                                     "OUTPUT_DSM": f"{o}/d.tif", "OUTPUT_SIGMA": f"{o}/s.tif"},
     ["overlap"]),
    ("aoi outside the views", "reconstruct", lambda d, o: {"VIEWS": _views(d), "AOI": "10,10.01,10,10.01 [EPSG:4326]",
                                                           "OUTPUT_DSM": f"{o}/d.tif", "OUTPUT_SIGMA": f"{o}/s.tif"},
     ["area of interest"]),
    ("band the views lack", "reconstruct", lambda d, o: {"VIEWS": _views(d), "BAND": 3, "OUTPUT_DSM": f"{o}/d.tif",
                                                         "OUTPUT_SIGMA": f"{o}/s.tif"}, ["--band"]),
    ("resolution far coarser than the GSD", "reconstruct", lambda d, o: {
        "VIEWS": _views(d), "RESOLUTION": 50.0, "OUTPUT_DSM": f"{o}/d.tif", "OUTPUT_SIGMA": f"{o}/s.tif"},
     ["resolution"]),
    ("model file garbage", "reconstruct", lambda d, o: {"VIEWS": _views(d), "MODEL": str(d / "model.safetensors"),
                                                        "OUTPUT_DSM": f"{o}/d.tif", "OUTPUT_SIGMA": f"{o}/s.tif"},
     ["model.safetensors"]),
    ("output is a view", "reconstruct", lambda d, o: {"VIEWS": _views(d), "OUTPUT_DSM": str(d / "img_01.tif"),
                                                      "OUTPUT_SIGMA": f"{o}/s.tif"}, ["img_01.tif", "overwritten"]),
    ("score garbage LAS", "scoreagainstreference", lambda d, o: {
        "DSM": str(d / "dsm.tif"), "REFERENCE_FILE": str(d / "garbage.las"), "REFERENCE_CRS": "EPSG:32631",
        "OUTPUT_JSON": f"{o}/m.json", "OUTPUT_HTML": f"{o}/r.html", "OUTPUT_ERROR": f"{o}/e.tif"}, ["garbage.las"]),
    ("score sigma on another grid", "scoreagainstreference", lambda d, o: {
        "DSM": str(d / "dsm.tif"), "SIGMA": str(d / "sigma_other_grid.tif"), "REFERENCE": str(d / "dsm.tif"),
        "OUTPUT_JSON": f"{o}/m.json", "OUTPUT_HTML": f"{o}/r.html", "OUTPUT_ERROR": f"{o}/e.tif"},
     ["sigma_other_grid"]),
    ("control height field missing", "applycontrol", lambda d, o: {
        "DSM": str(d / "dsm.tif"), "CONTROL_POINTS": str(d / "gcps.geojson"), "HEIGHT_FIELD": "elevation",
        "OUTPUT": f"{o}/c.tif", "OUTPUT_RESIDUALS": f"{o}/r.csv", "OUTPUT_REPORT": f"{o}/r.json"}, ["elevation"]),
    ("control output is its DSM", "applycontrol", lambda d, o: {
        "DSM": str(d / "dsm.tif"), "CONTROL_POINTS": str(d / "gcps.geojson"), "HEIGHT_FIELD": "height_m",
        "OUTPUT": str(d / "dsm.tif"), "OUTPUT_RESIDUALS": f"{o}/r.csv", "OUTPUT_REPORT": f"{o}/r.json"},
     ["dsm.tif", "overwritten"]),
    ("synthetic scene into a file", "generatesyntheticscene", lambda d, o: {
        "TIER": 0, "SEED": 9001, "SIZE": 64, "OUTPUT_FOLDER": str(d / "dsm.tif")}, ["dsm.tif"]),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_a_clear_processing_error(georay_provider, inputs, tmp_path, case):
    import processing
    from qgis.core import QgsProcessingException

    require_backend("reconstruct")
    _, alg, params, words = case
    out = tmp_path / "out"
    out.mkdir()
    before = _snapshot(inputs)
    feedback = LogPanel()
    with pytest.raises(QgsProcessingException) as refused:
        processing.run(f"georay:{alg}", params(inputs, out), feedback=feedback)
    message = str(refused.value)
    for word in words:
        assert word.lower() in message.lower(), message
    shown = "\n".join([message, *feedback.lines])
    assert "Traceback" not in shown and 'File "' not in shown, shown
    after = _snapshot(inputs)
    # QGIS' GDAL provider writes statistics to <raster>.aux.xml beside any raster layer it opens
    # (QGIS' own behaviour, as when a user adds the layer): every input itself must be unchanged
    assert {p: after.get(p) for p in before} == before, "an input changed"
    assert [p for p in set(after) - set(before) if not p.endswith(".aux.xml")] == [], "a file was left beside the inputs"
    assert list(out.iterdir()) == [], f"left behind: {list(out.iterdir())}"


def test_catalogue_covers_every_algorithm_that_writes():
    assert len(CASES) >= 12
    assert {c[1] for c in CASES} == {"reconstruct", "scoreagainstreference", "applycontrol", "generatesyntheticscene"}


def test_a_header_only_las_does_not_hang(georay_provider, inputs, tmp_path):
    """A LAS header claiming four billion points over a few bytes: refused from the header, at once."""
    import processing
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    require_backend("score")
    h = bytearray(227)
    h[0:4] = b"LASF"
    h[24:26] = bytes([1, 2])
    struct.pack_into("<HIIBHI", h, 94, 227, 227, 0, 0, 20, 4_000_000_000)
    las = tmp_path / "claims_too_much.las"
    las.write_bytes(bytes(h) + bytes(100))
    with pytest.raises(QgsProcessingException, match="claims_too_much.las"):
        processing.run("georay:scoreagainstreference", {
            "DSM": str(inputs / "dsm.tif"), "REFERENCE_FILE": str(las), "REFERENCE_CRS": "EPSG:32631",
            "OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html"),
            "OUTPUT_ERROR": str(tmp_path / "e.tif")}, feedback=QgsProcessingFeedback())
