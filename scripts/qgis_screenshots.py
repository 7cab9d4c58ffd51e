#!/usr/bin/env python3
"""Screenshots of GeoRay in a real QGIS desktop, under Xvfb, with demo outputs loaded.

Run with the system Python: ``python3 scripts/qgis_screenshots.py [--out build/screenshots]``.
It starts ``qgis`` under ``xvfb-run`` with a throw-away profile that enables the plugin from this
checkout, and runs itself inside QGIS (``--code``), where it makes the demo outputs with the
GeoRay algorithms — as far as the backend offers them:

- a synthetic scene (Generate Synthetic Scene), reconstructed (Reconstruct) into a DSM and σ,
  and scored against its truth (Score Against Reference: error raster and HTML report);
- without ``georay synth`` / ``reconstruct`` / a model: the Pleiades pair's S2P DSM from
  ``../shared/data`` (another pipeline's result, named as such) stands in for the DSM;
- control points placed with the control-point tool (heights sampled under the clicks), then
  Apply Control run in its dialog so that the residual table shows in the log.

Each PNG is listed with what it shows in ``<out>/screenshots.txt``; steps the backend cannot do
yet are listed there too, with the reason.
"""

import argparse
import os
import shutil
import subprocess
import sys
import time
import traceback
from pathlib import Path

INNER = "GEORAY_SCREENSHOTS_OUT"
try:
    SCRIPT = Path(__file__).resolve()
except NameError:  # QGIS' --code runs the file without __file__
    SCRIPT = Path(os.environ["GEORAY_SCREENSHOTS_SCRIPT"])
ROOT = SCRIPT.parents[1]
SHARED = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"
SCREEN = (1680, 1050)


# ------------------------------------------------------------------------------------ outside QGIS
def write_profile(profiles):
    """A fresh QGIS profile with the GeoRay plugin enabled and first-run prompts off."""
    ini = profiles / "profiles" / "default" / "QGIS" / "QGIS3.ini"
    ini.parent.mkdir(parents=True, exist_ok=True)
    ini.write_text(
        "[PythonPlugins]\ngeoray_qgis=true\nprocessing=true\n\n"
        "[qgis]\ncheckVersion=false\nshowTips322=false\nallowVersionCheck=false\n"
        "projOpenBehavior=0\n\n[core]\nNewsFeed\\httpsfeedqgisorg\\disabled=true\n\n"
        "[Projections]\nshowDatumTransformDialog=false\n"
    )


def run_outside(out, timeout_s):
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    profiles = out / "profile"
    shutil.rmtree(profiles, ignore_errors=True)
    write_profile(profiles)
    env = dict(os.environ, QGIS_PLUGINPATH=str(ROOT), GEORAY_SCREENSHOTS_SCRIPT=str(SCRIPT), **{INNER: str(out)})
    env.pop("QT_QPA_PLATFORM", None)  # a real (virtual) X display, not offscreen
    # QGIS' embedded Python must find the system interpreter's library, not a pyenv/venv one
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".pyenv" not in p and "venv" not in p)
    for key in [k for k in env if k.startswith(("PYENV", "PYTHONHOME", "PYTHONPATH", "VIRTUAL_ENV"))]:
        env.pop(key)
    command = ["xvfb-run", "-a", "-s", f"-screen 0 {SCREEN[0]}x{SCREEN[1]}x24", "qgis", "--profiles-path",
               str(profiles), "--nologo", "--noversioncheck", "--code", str(SCRIPT)]
    try:
        done = subprocess.run(command, env=env, timeout=timeout_s, capture_output=True, text=True)
        code = done.returncode
    except subprocess.TimeoutExpired:
        code = "timeout"
    listing = out / "screenshots.txt"
    if not listing.exists():
        print(f"QGIS ended ({code}) without writing {listing}; see {out / 'screenshots.log'}", file=sys.stderr)
        return 1
    print(listing.read_text())
    return 0


# ------------------------------------------------------------------------------------ inside QGIS
class Shots:
    """Writes screenshots and the list of what each shows."""

    def __init__(self, out):
        self.out = Path(out)
        self.lines = []
        self.log_file = open(self.out / "screenshots.log", "w", encoding="utf-8")

    def log(self, text):
        self.log_file.write(text.rstrip() + "\n")
        self.log_file.flush()

    def note(self, text):
        self.lines.append(text)
        self.log(text)

    def save(self, widget, name, what):
        from qgis.PyQt.QtWidgets import QApplication

        settle(400)
        QApplication.processEvents()
        path = self.out / name
        widget.grab().save(str(path))
        self.note(f"{name}: {what}")

    def finish(self):
        (self.out / "screenshots.txt").write_text("\n".join(self.lines) + "\n")
        self.log_file.close()


def settle(ms):
    from qgis.PyQt.QtCore import QEventLoop, QTimer

    loop = QEventLoop()
    QTimer.singleShot(ms, loop.quit)
    loop.exec_()


def wait_for(condition, timeout_s, step_ms=200):
    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > timeout_s:
            return False
        settle(step_ms)
    return True


def render(iface, extent=None):
    canvas = iface.mapCanvas()
    if extent is not None:
        canvas.setExtent(extent)
        canvas.zoomByFactor(1.05)
    canvas.refreshAllLayers()
    settle(300)
    canvas.waitWhileRendering()
    settle(300)


def backend_has(command):
    from georay_qgis import settings
    from georay_qgis.backend import check_backend

    return check_backend(settings.backend_python(), command)


def run_in_dialog(alg_id, params, shots, timeout_s=900):
    """Run an algorithm in its own dialog (as an analyst would); returns (dialog, results or None)."""
    import processing

    dialog = processing.createAlgorithmDialog(alg_id, params)
    dialog.resize(980, 760)
    dialog.show()
    finished = {}
    dialog.algorithmFinished.connect(lambda ok, results: finished.update(ok=ok, results=results))
    settle(500)
    dialog.runAlgorithm()
    if not wait_for(lambda: "ok" in finished, timeout_s):
        shots.log(f"{alg_id}: did not finish within {timeout_s} s")
        return dialog, None
    settle(500)
    return dialog, finished["results"] if finished.get("ok") else None


def layers_named(prefix):
    from qgis.core import QgsProject

    return [layer for layer in QgsProject.instance().mapLayers().values() if layer.name().startswith(prefix)]


def show_only(*prefixes):
    """Check the top-level result groups whose name starts with one of ``prefixes``; uncheck the rest."""
    from qgis.core import QgsLayerTreeGroup, QgsProject

    for node in QgsProject.instance().layerTreeRoot().children():
        if isinstance(node, QgsLayerTreeGroup):
            node.setItemVisibilityChecked(node.name().startswith(prefixes))


def set_visible(layer, visible):
    from qgis.core import QgsProject

    node = QgsProject.instance().layerTreeRoot().findLayer(layer.id())
    if node is not None:
        node.setItemVisibilityChecked(visible)
        node.setExpanded(visible)


def make_demo(shots, work):
    """DSM, σ, reference and views for the demo; returns a dict of layers (missing ones None)."""
    import processing
    from processing.tools import dataobjects
    from qgis.core import QgsRasterLayer

    from georay_qgis.styles import DSM, ResultGroup, StyledResult

    found = {"dsm": None, "sigma": None, "reference": None, "views": []}
    ok_synth, why_synth = backend_has("synth")
    ok_rec, why_rec = backend_has("reconstruct")
    if ok_synth:
        scene = processing.runAndLoadResults("georay:generatesyntheticscene", {
            "TIER": 0, "SEED": 9003, "SIZE": 192, "VIEW_COUNT": 3, "OUTPUT_FOLDER": str(work / "scene")})
        found["views"] = scene["OUTPUT_VIEWS"]
        found["reference"] = (layers_named("Truth DSM") or [None])[0]
    else:
        shots.note(f"(no synthetic scene: {why_synth})")
    if ok_synth and ok_rec:
        try:
            processing.runAndLoadResults("georay:reconstruct", {
                "VIEWS": found["views"], "DEVICE": 0, "OUTPUT_DSM": str(work / "dsm.tif"),
                "OUTPUT_SIGMA": str(work / "sigma.tif")})
            found["dsm"] = layers_named("DSM · ")[0]
            found["sigma"] = layers_named("σ")[0]
        except Exception as exc:  # the backend's own message, e.g. a model that is not there yet
            shots.note(f"(Reconstruct did not run: {exc})")
            found.update(sweep_baseline(shots, work, found["views"]))
    elif ok_synth:
        shots.note(f"(no Reconstruct: {why_rec})")
    if found["dsm"] is None:
        if found["reference"] is not None:
            found["dsm"] = found["reference"]
            shots.note("(the DSM shown is the synthetic scene's truth DSM)")
        else:
            copy = work / "s2p_dsm.tif"  # a copy: QGIS may write statistics next to what it opens
            shutil.copy(SHARED / "s2p_dsm.tif", copy)
            layer = QgsRasterLayer(str(copy), "S2P DSM, Pleiades pair (peer result, not GeoRay)")
            StyledResult.create(DSM, layer.name(), ResultGroup("GeoRay demo"), 10, with_hillshade=True)\
                .postProcessLayer(layer, dataobjects.createContext(), None)
            found["dsm"] = layer
            shots.note("(the DSM shown is the S2P DSM of the Pleiades pair, a stand-in until Reconstruct runs)")
    return found


def sweep_baseline(shots, work, views):
    """DSM and σ of the backend's classical plane-sweep estimator (no trained model needed),
    run through the plugin's runner and loaded with the plugin's styles, named as what they are."""
    from processing.tools import dataobjects
    from qgis.core import QgsProcessingFeedback, QgsRasterLayer

    from georay_qgis import settings
    from georay_qgis.algorithms.reconstruct import reconstruct_args
    from georay_qgis.backend import locate_backend
    from georay_qgis.runner import run_backend
    from georay_qgis.styles import DSM, SIGMA, ResultGroup, StyledResult

    dsm, sigma = work / "sweep_dsm.tif", work / "sweep_sigma.tif"
    args = reconstruct_args(views, dsm, sigma, device="cpu") + ["--estimator", "sweep"]
    try:
        run_backend(locate_backend(settings.backend_python()), "reconstruct", args, QgsProcessingFeedback(), [dsm, sigma])
    except Exception as exc:
        shots.note(f"(plane-sweep baseline did not run either: {exc})")
        return {}
    group, context = ResultGroup("GeoRay plane-sweep baseline"), dataobjects.createContext()
    layers = {"dsm": QgsRasterLayer(str(dsm), "DSM, plane-sweep baseline (m)"),
              "sigma": QgsRasterLayer(str(sigma), "σ, plane-sweep baseline (m)")}
    StyledResult.create(DSM, layers["dsm"].name(), group, 10, with_hillshade=True).postProcessLayer(layers["dsm"], context, None)
    StyledResult.create(SIGMA, layers["sigma"].name(), group, 0, visible=False).postProcessLayer(layers["sigma"], context, None)
    shots.note("(DSM and σ shown: the backend's plane-sweep baseline — `reconstruct --estimator sweep` — until the trained model ships)")
    return layers


def place_control_points(iface, shots, where_layer, height_layer, work):
    """Click the canvas with the control-point tool over ``where_layer``; heights sampled from
    ``height_layer`` under each click (the scene's truth plays the analyst's survey). The points
    are kept in a GeoPackage under ``work`` (the project is unsaved)."""
    from qgis.core import QgsPointXY

    from georay_qgis.control_points import control_points_layer
    from georay_qgis.maptool import ControlPointTool, HeightAnswer

    canvas = iface.mapCanvas()
    extent = where_layer.extent()
    spots = [(0.35, 0.3), (0.68, 0.33), (0.5, 0.52), (0.33, 0.7), (0.66, 0.68)]
    added = []
    for fx, fy in spots:
        point = QgsPointXY(extent.xMinimum() + fx * extent.width(), extent.yMaximum() - fy * extent.height())

        def ask(default_id, preview, click):
            return HeightAnswer(default_id, 0.1, reference_layer=height_layer)

        tool = ControlPointTool(canvas, ask=ask, inform=shots.log, folder=work / "control_points")
        feature = tool.add_point_at(point)
        if feature is not None:
            added.append(feature)
    layer = control_points_layer(create=False)
    shots.log(f"{len(added)} control points placed")
    return layer


def shoot_control_dialog(iface, shots, dsm):
    """The control-point dialog as a click on the DSM opens it: where, which DSM, datum, no height yet."""
    from qgis.core import QgsPointXY, QgsProject

    from georay_qgis.maptool import HeightDialog, describe_click, sample_height

    canvas = iface.mapCanvas()
    extent = canvas.mapSettings().layerExtentToOutputExtent(dsm, dsm.extent())
    point = QgsPointXY(extent.xMinimum() + 0.42 * extent.width(), extent.yMaximum() - 0.4 * extent.height())
    crs, context = canvas.mapSettings().destinationCrs(), QgsProject.instance().transformContext()
    dialog = HeightDialog("GCP6", lambda raster: sample_height(raster, point, crs, context),
                          describe_click(QgsProject.instance(), point, crs), iface.mainWindow())
    dialog.resize(560, dialog.sizeHint().height())
    dialog.show()
    shots.save(dialog, "02b_control_point_dialog.png",
               "the control-point dialog: the click's coordinates, the DSM under it and its vertical datum; no default height (OK waits for one); only non-GeoRay rasters offered for sampling")
    dialog.close()


def shoot_settings(shots):
    """The GeoRay page of the Processing options (Settings → Options → Processing → Providers)."""
    from processing.gui.ConfigDialog import ConfigOptionsPage
    from qgis.PyQt.QtWidgets import QAbstractItemView, QDialog, QVBoxLayout

    dialog = QDialog()
    dialog.setWindowTitle("Options — Processing")
    layout = QVBoxLayout(dialog)
    page = ConfigOptionsPage(dialog)
    layout.addWidget(page)
    dialog.resize(900, 420)
    config = page.config_widget
    tree, model = config.tree, config.model
    tree.collapseAll()
    for providers in model.findItems("Providers"):
        tree.expand(providers.index())
        for row in range(providers.rowCount()):
            item = providers.child(row)
            if item.text() == "GeoRay":
                tree.expand(item.index())
                tree.scrollTo(item.index(), QAbstractItemView.PositionAtTop)
    config.adjustColumns()
    dialog.show()
    shots.save(dialog, "07_settings.png", "Options → Processing → Providers → GeoRay: backend Python, default device, models folder")
    dialog.close()


def run_inside(out):
    from qgis.core import QgsProject
    from qgis.PyQt.QtCore import QSize, Qt
    from qgis.PyQt.QtWidgets import QDockWidget
    from qgis.utils import iface, plugins

    shots = Shots(out)
    work = Path(out) / "data"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    try:
        window = iface.mainWindow()
        window.resize(QSize(*SCREEN))
        window.move(0, 0)
        settle(1500)
        shots.log(f"plugins loaded: {sorted(plugins)}")
        import processing  # noqa: F401 (the Processing plugin is loaded by now)

        for dock in window.findChildren(QDockWidget):
            if dock.objectName() == "Browser":
                dock.hide()
            if dock.objectName() == "Layers":
                window.resizeDocks([dock], [450], Qt.Horizontal)
            if dock.objectName() == "ProcessingToolbox" or dock.windowTitle() == "Processing Toolbox":
                dock.show()
                search = [w for w in dock.findChildren(object) if w.metaObject().className() == "QgsFilterLineEdit"]
                if search:
                    search[0].setText("GeoRay")
        demo = make_demo(shots, work)
        dsm = demo["dsm"]
        render(iface, dsm.extent())

        dialog = processing.createAlgorithmDialog("georay:reconstruct", {"VIEWS": demo["views"] or
                                                  [str(SHARED / "img_01.tif"), str(SHARED / "img_02.tif")]})
        dialog.show()  # at its default size: the labels must fit it
        shots.save(dialog, "01_reconstruct_dialog.png", "the Reconstruct dialog at its default size: views, reference view (one of the views), AOI, resolution, device, datum, outputs")
        dialog.close()
        dialog = processing.createAlgorithmDialog("georay:applycontrol", {})
        dialog.show()
        shots.save(dialog, "01b_apply_control_defaults.png", "Apply Control opened with no parameters: the DSM defaults to the newest GeoRay DSM, not the σ layer")
        dialog.close()

        shots.log(f"project CRS after the first result: {QgsProject.instance().crs().authid()}")
        points = place_control_points(iface, shots, dsm, demo["reference"] or dsm, work)
        dsm_group = QgsProject.instance().layerTreeRoot().findLayer(dsm.id()).parent().name()
        show_only(dsm_group)
        render(iface, dsm.extent())
        shots.save(window, "02_dsm_and_control_points.png",
                   "main window: DSM with its elevation ramp, the hillshade multiplied over it only, grouped; the labelled control points; the GeoRay toolbar button and toolbox")
        shoot_control_dialog(iface, shots, dsm)

        if demo["sigma"] is not None:
            set_visible(demo["sigma"], True)
            render(iface)
            shots.save(window, "03_sigma.png", "σ (1-sigma height uncertainty) with its sequential ramp and legend in metres")
            set_visible(demo["sigma"], False)

        if backend_has("control")[0] and points is not None and points.featureCount():
            dialog, results = run_in_dialog("georay:applycontrol", {
                "DSM": dsm.source(), "CONTROL_POINTS": points.id(), "HEIGHT_FIELD": "height_m", "MODE": 0,
                "OUTPUT": str(work / "dsm_control.tif"), "OUTPUT_RESIDUALS": str(work / "residuals.csv"),
                "OUTPUT_REPORT": str(work / "control.json")}, shots)
            tabs = dialog.findChildren(object)
            for tab in tabs:
                if tab.metaObject().className() == "QTabWidget":
                    tab.setCurrentIndex(1)
            shots.save(dialog, "04_apply_control_log.png", "Apply Control after its run: the backend's progress and the residual table in the log")
            dialog.close()
            render(iface)  # no show_only: loading the run hides the earlier ones by itself
            shots.save(window, "04b_dsm_corrected.png",
                       "two runs loaded: the DSM after Apply Control drawn alone (same height colours as its input), the earlier run's group unchecked")

        if backend_has("score")[0] and demo["reference"] is not None and demo["dsm"] is not demo["reference"]:
            dialog, results = run_in_dialog("georay:scoreagainstreference", {
                "DSM": dsm.source(), "SIGMA": demo["sigma"].source() if demo["sigma"] else None,
                "REFERENCE": demo["reference"].source(), "OUTPUT_JSON": str(work / "metrics.json"),
                "OUTPUT_HTML": str(work / "report.html"), "OUTPUT_ERROR": str(work / "error.tif")}, shots)
            dialog.close()
            error = layers_named("Error DSM")
            if error:
                show_only("GeoRay Score")
                render(iface)
                shots.save(window, "05_error_raster.png", "the error raster DSM − reference, diverging ramp centred on 0")
            if results:
                shoot_report(shots, results["OUTPUT_HTML"])
        else:
            shots.note("(no Score Against Reference shot: it needs a GeoRay DSM and a reference, i.e. synth + reconstruct)")
        shoot_settings(shots)
    except Exception:
        shots.note("screenshot run failed:\n" + traceback.format_exc())
    finally:
        shots.finish()
        from qgis.core import QgsProject

        QgsProject.instance().setDirty(False)
        os._exit(0)


def shoot_report(shots, html_path):
    from qgis.PyQt.QtCore import QUrl
    from qgis.PyQt.QtWebKitWidgets import QWebView

    view = QWebView()
    view.resize(1100, 1300)
    loaded = {}
    view.loadFinished.connect(lambda ok: loaded.update(ok=ok))
    view.load(QUrl.fromLocalFile(str(html_path)))
    view.show()
    wait_for(lambda: "ok" in loaded, 30)
    shots.save(view, "06_score_report.png", "the HTML report of Score Against Reference (what the results viewer opens)")
    view.close()


def main(argv=None):
    parser = argparse.ArgumentParser(description="Screenshots of GeoRay in QGIS under Xvfb")
    parser.add_argument("--out", default=str(ROOT / "build" / "screenshots"), help="folder for the PNGs")
    parser.add_argument("--timeout", type=int, default=1500, help="seconds QGIS may take")
    args = parser.parse_args(argv)
    return run_outside(Path(args.out).resolve(), args.timeout)


if os.environ.get(INNER):
    run_inside(os.environ[INNER])
elif __name__ == "__main__":
    sys.exit(main())
