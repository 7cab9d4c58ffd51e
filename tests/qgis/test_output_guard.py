"""The algorithms refuse an output that would overwrite an input, before the backend starts.

The same rule as the backend's (georay_qgis/file_safety.py is the backend's file): the same path,
a hard link, a symbolic link, or a file that belongs to an input (its RPC sidecar). The
message names both parameters; the input stays byte for byte as it was; no command was run.
"""

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from .conftest import PLEIADES, make_raster, surface

LINKS = ("same path", "hard link", "symbolic link")


def _alias(path, how):
    path = Path(path)
    if how == "same path":
        return str(path)
    alias = path.with_name(f"alias_{how.replace(' ', '_')}{path.suffix}")
    (os.link if how == "hard link" else os.symlink)(path, alias)
    return str(alias)


def _digest(paths):
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


def _refused(alg_id, params, protected, *needles):
    """processing.run refuses with a message naming ``needles``; no backend command; ``protected`` unchanged."""
    import processing
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    class Recorder(QgsProcessingFeedback):
        commands = []

        def pushCommandInfo(self, text):  # noqa: N802 (QGIS' name)
            self.commands.append(text)

    before = _digest(protected)
    feedback = Recorder()
    with pytest.raises(QgsProcessingException) as refused:
        processing.run(alg_id, params, feedback=feedback)
    message = str(refused.value)
    for needle in needles:
        assert needle in message, message
    assert "overwritten" in message or "is a file" in message, message
    assert feedback.commands == [], "the backend was started"
    assert _digest(protected) == before
    return message


@pytest.fixture()
def views(tmp_path):
    return [str(shutil.copy(PLEIADES / name, tmp_path / name)) for name in ("img_01.tif", "img_02.tif")]


@pytest.mark.parametrize("how", LINKS)
def test_reconstruct_refuses_a_view_as_output(georay_provider, tmp_path, views, how):
    _refused("georay:reconstruct", {"VIEWS": views, "OUTPUT_DSM": _alias(views[0], how),
                                    "OUTPUT_SIGMA": str(tmp_path / "s.tif")}, views, "DSM output", "view")
    assert not (tmp_path / "s.tif").exists()


def test_reconstruct_refuses_a_views_rpc_sidecar_and_one_file_for_both_outputs(georay_provider, tmp_path, views):
    rpb = tmp_path / "img_02.RPB"
    rpb.write_text("its RPC\n")
    _refused("georay:reconstruct", {"VIEWS": views, "OUTPUT_DSM": str(tmp_path / "d.tif"), "OUTPUT_SIGMA": str(rpb)},
             [*views, rpb], "σ output", "belongs to view")
    _refused("georay:reconstruct", {"VIEWS": views, "OUTPUT_DSM": str(tmp_path / "d.tif"),
                                    "OUTPUT_SIGMA": str(tmp_path / "d.tif")}, views, "σ output", "DSM output")


@pytest.mark.parametrize("how", LINKS)
def test_score_refuses_an_input_as_output(georay_provider, tmp_path, how):
    dsm = make_raster(tmp_path / "dsm.tif", surface(32) + 1.0)
    reference = make_raster(tmp_path / "reference.tif", surface(32))
    outputs = {"OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html")}
    _refused("georay:scoreagainstreference", {"DSM": dsm, "REFERENCE": reference, **outputs,
                                              "OUTPUT_ERROR": _alias(reference, how)},
             [dsm, reference], "error raster", "reference")


def test_apply_control_refuses_the_dsm_or_the_points_file_as_output(georay_provider, tmp_path):
    from qgis.core import QgsVectorLayer

    dsm = make_raster(tmp_path / "dsm.tif", surface(32))
    points_csv = tmp_path / "points.csv"
    points_csv.write_text("x,y,height\n500010.5,3999990.5,100\n")
    points = QgsVectorLayer(f"file://{points_csv}?type=csv&xField=x&yField=y&crs=EPSG:32631", "points", "delimitedtext")
    assert points.isValid()
    common = {"DSM": dsm, "CONTROL_POINTS": points, "HEIGHT_FIELD": "height",
              "OUTPUT_REPORT": str(tmp_path / "r.json")}
    _refused("georay:applycontrol", {**common, "OUTPUT": dsm, "OUTPUT_RESIDUALS": str(tmp_path / "res.csv")},
             [dsm, points_csv], "corrected DSM", "DSM")
    _refused("georay:applycontrol", {**common, "OUTPUT": str(tmp_path / "c.tif"), "OUTPUT_RESIDUALS": str(points_csv)},
             [dsm, points_csv], "residuals table", "control points")


def test_gauge_refuses_a_view_as_report(georay_provider, views):
    _refused("georay:gaugediagnostics", {"VIEWS": views, "OUTPUT_JSON": _alias(views[1], "hard link")}, views,
             "gauge report", "view")


def test_synthetic_scene_refuses_a_file_as_its_folder(georay_provider, tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("mine")
    _refused("georay:generatesyntheticscene", {"TIER": 0, "SEED": 9000, "VIEW_COUNT": 2, "OUTPUT_FOLDER": str(target)},
             [target], "Scene folder")
