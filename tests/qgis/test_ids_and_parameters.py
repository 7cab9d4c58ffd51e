"""Provider and algorithm ids and parameter names: the contract scripts and models rely on."""

import pytest

EXPECTED = {
    "reconstruct": ["VIEWS", "REFERENCE_VIEW", "AOI", "AOI_LAYER", "RESOLUTION", "DEVICE", "MODEL",
                    "BAND", "VERTICAL_DATUM", "SCHEDULER", "OUTPUT_DSM", "OUTPUT_SIGMA", "OUTPUT_NEXT_VIEW"],
    "applycontrol": ["DSM", "CONTROL_POINTS", "HEIGHT_FIELD", "MODE", "FIT", "OUTPUT", "OUTPUT_RESIDUALS", "OUTPUT_REPORT"],
    "scoreagainstreference": ["DSM", "SIGMA", "REFERENCE", "REFERENCE_POINTS", "REFERENCE_FILE", "REFERENCE_CRS",
                              "REFERENCE_DATUM", "DSM_DATUM", "CONTROL_K", "CLASSES", "CLASSES_CONVENTION", "MASK_WATER",
                              "OUTPUT_HTML", "OUTPUT_JSON", "OUTPUT_ERROR"],
    "gaugediagnostics": ["VIEWS", "HEIGHT", "OUTPUT_JSON"],
    "generatesyntheticscene": ["TIER", "SEED", "SIZE", "VIEW_COUNT", "OUTPUT_FOLDER"],
}


def test_provider_id_and_algorithm_ids(georay_provider):
    assert georay_provider.id() == "georay"
    assert sorted(alg.id() for alg in georay_provider.algorithms()) == sorted(f"georay:{n}" for n in EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_parameter_names(georay_provider, name):
    from qgis.core import QgsApplication

    alg = QgsApplication.processingRegistry().createAlgorithmById(f"georay:{name}")
    assert [p.name() for p in alg.parameterDefinitions()] == EXPECTED[name]
    assert alg.shortHelpString().strip()
    assert alg.group() and alg.groupId()


def test_each_algorithm_lives_in_a_file_named_after_its_id(georay_provider):
    import importlib

    for alg in georay_provider.algorithms():
        module = importlib.import_module(f"georay_qgis.algorithms.{alg.name()}")
        assert type(alg).__module__ == module.__name__


def test_expert_options_are_advanced(georay_provider):
    from qgis.core import QgsApplication, QgsProcessingParameterDefinition

    alg = QgsApplication.processingRegistry().createAlgorithmById("georay:reconstruct")
    for name in ("MODEL", "BAND", "SCHEDULER"):
        assert alg.parameterDefinition(name).flags() & QgsProcessingParameterDefinition.FlagAdvanced


def test_html_report_opens_in_results_viewer(georay_provider):
    from qgis.core import QgsApplication, QgsProcessingOutputHtml

    alg = QgsApplication.processingRegistry().createAlgorithmById("georay:scoreagainstreference")
    assert isinstance(alg.outputDefinition("OUTPUT_HTML"), QgsProcessingOutputHtml)


def test_control_points_default_to_the_georay_layer(georay_provider):
    """The GeoRay layer when the project has it; none otherwise (a missing default makes the dialog warn)."""
    from qgis.core import QgsApplication, QgsProject

    from georay_qgis.control_points import control_points_layer

    registry = QgsApplication.processingRegistry()
    QgsProject.instance().clear()
    assert registry.createAlgorithmById("georay:applycontrol").parameterDefinition("CONTROL_POINTS").defaultValue() is None
    control_points_layer(QgsProject.instance(), create=True)
    try:
        alg = registry.createAlgorithmById("georay:applycontrol")
        assert alg.parameterDefinition("CONTROL_POINTS").defaultValue() == "GeoRay control points"
        assert alg.parameterDefinition("HEIGHT_FIELD").defaultValue() == "height_m"
    finally:
        QgsProject.instance().clear()
