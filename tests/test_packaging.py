"""The wheel ships every subpackage, the themes and serve's page template.

pyproject.toml lists the packages by hand, because the top-level ``themes/``
folder is shipped as ``emir_console.themes`` (setuptools' discovery cannot map a
folder outside the package into it). A subpackage missing from that list would
silently drop out of the wheel; this builds the wheel and checks.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_wheel_holds_every_subpackage_and_theme(tmp_path: Path) -> None:
    # Built as pip builds it for users: in an isolated environment with the build
    # backend pyproject.toml names (the registry is reachable here, as for installs).
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(tmp_path)],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = tmp_path.glob("emir_console-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = sorted(
        str(init.parent.relative_to(ROOT)) for init in (ROOT / "emir_console").rglob("__init__.py")
    )
    assert len(packages) >= 4
    missing = [p for p in packages if f"{p}/__init__.py" not in names]
    assert not missing, f"add these to [tool.setuptools] packages: {missing}"
    modules = [str(m.relative_to(ROOT)) for m in (ROOT / "emir_console").rglob("*.py")]
    assert not [m for m in modules if m not in names]
    themes = sorted(t.name for t in (ROOT / "themes").glob("*.toml"))
    assert themes and all(f"emir_console/themes/{t}" in names for t in themes)
    # serve's own page (textual-serve's stock one links a web font): package data.
    assert "emir_console/lab/templates/app_index.html" in names
