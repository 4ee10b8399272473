"""`pip install .` (not only editable) ships the cards, schemas and the bundled sample."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_wheel_ships_data(tmp_path):
    import hatchling  # noqa: F401  (a test dependency: a missing one fails, never skips)
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path)], check=True, capture_output=True)
    wheel = next(tmp_path.glob("flypose_data-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for card in (REPO / "converters").glob("*.yaml"):
        assert f"flypose_data/_data/converters/{card.name}" in names
    for schema in (REPO / "schemas").glob("*.json"):
        assert f"flypose_data/_data/schemas/{schema.name}" in names
    assert "flypose_data/sample/visdrone/train/annotations/s0001.txt" in names
    assert "flypose_data/_data/recipes/sample.yaml" in names  # the notebook builds it from any folder
    assert "flypose_data/sample/seadronessee/annotations/instances_train.json" in names
    sample_bytes = sum(zipfile.ZipFile(wheel).getinfo(n).file_size for n in names if "/sample/" in n)
    assert sample_bytes < 2 * 1024 * 1024


def test_sample_is_reproducible(tmp_path):
    """scripts/make_sample.py regenerates the committed annotations byte for byte."""
    subprocess.run([sys.executable, str(REPO / "scripts/make_sample.py"), "--out", str(tmp_path / "s")],
                   check=True, capture_output=True)
    shipped = REPO / "flypose_data" / "sample"
    for f in shipped.rglob("*"):
        if f.is_file() and f.suffix in (".txt", ".json", ".xml", ".md"):
            assert (tmp_path / "s" / f.relative_to(shipped)).read_bytes() == f.read_bytes(), f
