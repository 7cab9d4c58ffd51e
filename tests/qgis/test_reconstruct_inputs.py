"""Reconstruct's area of interest (extent or polygon layer → lon/lat or GeoJSON) and its safety net."""

import json

import pytest


def _alg():
    from qgis.core import QgsApplication

    return QgsApplication.processingRegistry().createAlgorithmById("georay:reconstruct")


def _context():
    from qgis.core import QgsProcessingContext, QgsProject

    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    return context


def test_extent_in_utm_becomes_lon_lat(georay_provider):
    lonlat, aoi_file = _alg()._aoi({"AOI": "500000,500100,3999900,4000000 [EPSG:32631]"}, _context())
    assert aoi_file is None
    min_lon, min_lat, max_lon, max_lat = lonlat
    assert min_lon == pytest.approx(3.0, abs=1e-4) and max_lon == pytest.approx(3.0011, abs=1e-3)
    assert 36.1 < min_lat < max_lat < 36.2 and (max_lat - min_lat) == pytest.approx(100 / 111000, rel=0.05)


def test_polygon_layer_becomes_wgs84_geojson(georay_provider):
    from qgis.core import QgsFeature, QgsGeometry, QgsVectorLayer

    layer = QgsVectorLayer("Polygon?crs=EPSG:32631", "aoi", "memory")
    feature = QgsFeature()
    feature.setGeometry(QgsGeometry.fromWkt("POLYGON((500000 3999900, 500100 3999900, 500100 4000000, 500000 3999900))"))
    layer.dataProvider().addFeatures([feature])
    lonlat, path = _alg()._aoi({"AOI_LAYER": layer}, _context())
    assert lonlat is None
    collection = json.loads(open(path).read())
    ring = collection["features"][0]["geometry"]["coordinates"][0]
    assert collection["features"][0]["geometry"]["type"] == "Polygon" and len(ring) == 4
    assert all(2.99 < lon < 3.01 and 36.1 < lat < 36.2 for lon, lat in ring)


def test_extent_and_polygon_together_are_refused(georay_provider, run_alg, tmp_path):
    from qgis.core import QgsProcessingException, QgsVectorLayer

    from .conftest import PLEIADES

    layer = QgsVectorLayer("Polygon?crs=EPSG:4326", "aoi", "memory")
    with pytest.raises(QgsProcessingException, match="either as an extent or as a polygon layer"):
        run_alg("georay:reconstruct", {"VIEWS": [str(PLEIADES / "img_01.tif"), str(PLEIADES / "img_02.tif")],
                                       "AOI": "0,1,0,1 [EPSG:4326]", "AOI_LAYER": layer,
                                       "OUTPUT_DSM": str(tmp_path / "d.tif"), "OUTPUT_SIGMA": str(tmp_path / "s.tif")})


def test_a_bug_becomes_a_clear_message_not_a_traceback(georay_provider):
    from qgis.core import QgsProcessingContext, QgsProcessingException, QgsProcessingFeedback

    from georay_qgis.algorithms.gaugediagnostics import GaugeDiagnosticsAlgorithm

    class Broken(GaugeDiagnosticsAlgorithm):
        def process(self, parameters, context, feedback):
            return {}["missing"]

    debug = []
    feedback = QgsProcessingFeedback()
    feedback.pushDebugInfo = debug.append
    with pytest.raises(QgsProcessingException) as info:
        Broken().processAlgorithm({}, QgsProcessingContext(), feedback)
    assert "Internal error in the GeoRay plugin (KeyError: 'missing')" in str(info.value)
    assert "Traceback" not in str(info.value) and "Traceback" in debug[0]


def _shifted_view(tmp_path, name, dlon):
    """A small view whose RPC camera is the Pléiades one moved ``dlon`` degrees east."""
    from osgeo import gdal

    from .conftest import PLEIADES, make_raster, surface

    rpc = dict(gdal.Open(str(PLEIADES / "img_01.tif")).GetMetadata("RPC"))
    rpc["LONG_OFF"] = str(float(rpc["LONG_OFF"]) + dlon)
    return make_raster(tmp_path / name, surface(32), rpc=rpc)


def test_views_that_do_not_overlap_are_refused_in_a_second(georay_provider, run_alg, tmp_path):
    import time

    from qgis.core import QgsProcessingException

    from .conftest import PLEIADES

    far = _shifted_view(tmp_path, "far.tif", 0.5)
    start = time.monotonic()
    with pytest.raises(QgsProcessingException, match="View 'far' does not overlap the reference view 'img_01'.* km apart"):
        run_alg("georay:reconstruct", {"VIEWS": [str(PLEIADES / "img_01.tif"), far],
                                       "OUTPUT_DSM": str(tmp_path / "d.tif"), "OUTPUT_SIGMA": str(tmp_path / "s.tif")})
    assert time.monotonic() - start < 5.0 and not (tmp_path / "d.tif").exists()


def test_footprints_of_the_pleiades_pair_overlap(qgis_app):
    from georay_qgis.footprints import footprint, footprint_problem

    from .conftest import PLEIADES

    views = [(str(PLEIADES / "img_01.tif"), "img_01"), (str(PLEIADES / "img_02.tif"), "img_02")]
    a, b = (footprint(path) for path, _ in views)
    assert a.intersection(b).area() > 0.3 * a.area()
    assert all(55.5 < p.x() < 55.8 and -21.4 < p.y() < -21.1 for p in a.asPolygon()[0])  # Réunion
    assert footprint_problem(views) == "" and footprint_problem(views, reference=1) == ""


def test_reference_view_is_picked_from_the_views(georay_provider, tmp_path):
    from qgis.core import QgsRasterLayer

    from .conftest import PLEIADES, make_raster, surface

    views = [QgsRasterLayer(str(PLEIADES / name), name) for name in ("img_01.tif", "img_02.tif")]
    alg = _alg()
    assert alg.parameterDefinition("REFERENCE_VIEW").type() == "raster"
    assert alg._reference_index({}, _context(), views) == 0  # empty = the first
    assert alg._reference_index({"REFERENCE_VIEW": str(PLEIADES / "img_02.tif")}, _context(), views) == 1
    other = make_raster(tmp_path / "other.tif", surface(8))
    assert alg._reference_index({"REFERENCE_VIEW": other}, _context(), views) is None
