"""The command line: sub-commands, the JSON-lines protocol, exit codes, atomic outputs."""

import json
import subprocess
import sys

import pytest

from georay.cli import main
from georay.io import atomic_output

from .conftest import PAIR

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
