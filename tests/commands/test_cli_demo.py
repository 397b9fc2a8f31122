"""`planeseg demo` in a subprocess: it runs on the bundled samples and says what model it used."""
import json
import subprocess
import sys

from planesegnet.api import ASSETS, BUNDLED_MODEL


def test_demo_writes_overlays_and_json(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "planesegnet", "demo", "--out", str(tmp_path / "demo")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    samples = sorted(p.stem for p in (ASSETS / "samples").iterdir())
    assert len(samples) >= 4
    for stem in samples:
        assert (tmp_path / "demo" / f"{stem}_overlay.jpg").stat().st_size > 0
        record = json.loads((tmp_path / "demo" / f"{stem}.json").read_text())
        assert record["width"] > 0 and isinstance(record["planes"], list)
    assert (tmp_path / "demo" / "results.json").is_file()
    if BUNDLED_MODEL.is_file():
        assert "bundled model" in proc.stdout
    else:
        assert "RANDOMLY INITIALISED" in proc.stdout
    assert str((tmp_path / "demo").resolve()) in proc.stdout
