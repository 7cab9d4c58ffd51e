"""The command line: sub-commands, the JSON-lines protocol, exit codes, atomic outputs."""

import json
import os
import stat
import subprocess
import sys

import pytest

from georay.cli import main
from georay.io import atomic_output

from .conftest import PAIR, RPC_FILES

IMAGES = [str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif")]


def _events(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_help_is_fast_and_lists_commands():
    out = subprocess.run([sys.executable, "-m", "georay", "--help"], capture_output=True, text=True, check=True)
    assert "geometry" in out.stdout and "gauge" in out.stdout
    # torch is imported late: --help must not load it
    probe = subprocess.run([sys.executable, "-c", "import sys; from georay.cli import build_parser; build_parser(); "
                            "print('torch' in sys.modules)"], capture_output=True, text=True, check=True)
    assert probe.stdout.strip() == "False"


def test_geometry_protocol(tmp_path, capsys):
    geojson = tmp_path / "footprints.geojson"
    code = main(["geometry", "--images", *IMAGES, "--height", "2320", "--out-geojson", str(geojson),
                 "--progress", "json"])
    assert code == 0
    events = _events(capsys.readouterr().out)
    kinds = [e["event"] for e in events]
    assert kinds[-1] == "result" and "progress" in kinds and "log" in kinds
    fractions = [e["fraction"] for e in events if e["event"] == "progress"]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    pair = events[-1]["outputs"]["pairs"][0]
    # the Reunion pair: ~15 deg convergence, B/H ~0.26, ~0.52 px of parallax per metre
    assert 14.0 < pair["convergence_deg"] < 16.0
    assert 0.45 < pair["disparity_rate_px_per_m"] < 0.6
    fc = json.loads(geojson.read_text())
    assert len(fc["features"]) == 2
    ring = fc["features"][0]["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and 55.6 < ring[0][0] < 55.7 and -21.3 < ring[0][1] < -21.2


def test_bad_input_gives_error_event_and_exit_2(tmp_path, capsys):
    plain = tmp_path / "plain.txt"
    plain.write_text("nothing here\n")
    code = main(["geometry", "--images", str(plain), "--progress", "json"])
    assert code == 2
    last = _events(capsys.readouterr().out)[-1]
    assert last["event"] == "error" and "plain.txt" in last["message"]


def test_atomic_output_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.tif"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with atomic_output(target) as tmp:
        tmp.write_text("whole")
    assert target.read_text() == "whole" and len(list(tmp_path.iterdir())) == 1


def test_sigterm_cancels_with_protocol_event(tmp_path):
    """SIGTERM (QGIS' Cancel) ends the backend with a Cancelled event and exit code 130."""
    script = (
        "import time, georay.cli as cli\n"
        "from georay.commands import geometry\n"
        "def slow(args, reporter):\n"
        "    reporter.progress(0.1, 'working')\n"
        "    time.sleep(30)\n"
        "geometry.run = slow\n"
        "raise SystemExit(cli.main(['geometry', '--images', 'x', '--progress', 'json']))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    first = json.loads(proc.stdout.readline())
    assert first["event"] == "progress"
    proc.terminate()
    rest = proc.stdout.read()
    assert proc.wait(timeout=10) == 130
    assert _events(rest)[-1]["kind"] == "Cancelled"


# --- argument errors are bad input too: exit code 2 and an error event naming the option -------

@pytest.mark.parametrize("argv, needles", [
    (["reconstruct", "--images", "a.tif", "b.tif", "--out-dsm", "d.tif", "--out-sigma", "s.tif", "--resolution", "abc"],
     ("georay reconstruct", "--resolution", "'abc'")),
    (["reconstruct", "--images", "a.tif", "b.tif", "--out-dsm", "d.tif", "--out-sigma", "s.tif", "--estimator", "magic"],
     ("--estimator", "'magic'", "sweep")),
    (["reconstruct", "--images", "a.tif", "b.tif", "--out-dsm", "d.tif"], ("required", "--out-sigma")),
    (["score", "--out-json", "m.json", "--colour", "red"], ("georay score", "unrecognized", "--colour")),
    (["no-such-command"], ("no-such-command",)),
    ([], ("no command",)),
])
def test_argument_errors_end_in_an_error_event(argv, needles):
    done = subprocess.run([sys.executable, "-m", "georay", *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    events = _events(done.stdout)
    assert events and events[-1]["event"] == "error" and events[-1]["kind"] == "BadInput", done.stdout + done.stderr
    for needle in needles:
        assert needle in events[-1]["message"]
    assert "Traceback" not in done.stderr


def test_argument_errors_on_a_terminal_get_argparse_usage(capsys):
    code = main(["gauge", "--images", "a.tif", "--grid", "many", "--progress", "bar"])
    err = capsys.readouterr()
    assert code == 2 and err.out == ""
    assert err.err.startswith("usage: georay gauge") and "georay gauge: error: argument --grid" in err.err


# --- outputs get the permissions of any new file ----------------------------------------------

def test_outputs_get_the_umask_permissions_not_mkstemps_0600(tmp_path, capsys):
    old = os.umask(0o022)
    try:
        with atomic_output(tmp_path / "plain.json") as tmp:
            tmp.write_text("{}")
        assert main(["gauge", "--images", *IMAGES, "--grid", "5", "--out-json", str(tmp_path / "gauge.json"),
                     "--progress", "json"]) == 0
        os.umask(0o077)
        with atomic_output(tmp_path / "private.json") as tmp:
            tmp.write_text("{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "plain.json").st_mode) == 0o644
    assert stat.S_IMODE(os.stat(tmp_path / "gauge.json").st_mode) == 0o644
    assert stat.S_IMODE(os.stat(tmp_path / "private.json").st_mode) == 0o600


# --- RPC files where images are expected --------------------------------------------------------

def test_gauge_on_rpc_files_takes_the_image_size_from_the_rpc(tmp_path, capsys):
    files = [str(PAIR / "rpc_01.xml"), str(RPC_FILES / "rpc_WV2.xml"), str(RPC_FILES / "JAX_068_001_RGB.json")]
    code = main(["gauge", "--images", *files, "--grid", "7", "--out-json", str(tmp_path / "g.json"), "--progress", "json"])
    events = _events(capsys.readouterr().out)
    assert code == 0, events[-1]
    notes = [e["message"] for e in events if e["event"] == "log" and "normalisation domain" in e["message"]]
    assert len(notes) == 3 and notes[0].startswith("rpc_01.xml: no image given: size 1024 x 1024 px")
    report = json.loads((tmp_path / "g.json").read_text())
    # the crop's RPC (offsets of the full scene, scale of the crop) is sampled on its own domain:
    # a constant datum shift is absorbed as well as from the image itself
    assert report["views"][0]["summary"]["constant"]["residual_max_px"] < 1e-3
    assert report["plane_residual_max_px"] < 2.0
