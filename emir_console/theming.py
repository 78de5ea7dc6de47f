"""Console themes: Textual's built-ins plus TOML themes shipped in ``themes/``.

User themes in ``<config dir>/themes/*.toml`` load too; a broken file is
reported (``failed``), never fatal. The chosen theme is remembered in
``<config dir>/ui.toml``.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields
from importlib import resources
from pathlib import Path

from textual.theme import Theme

from emir_console.config import default_config_path

DEFAULT_THEME = "emir-polygon"
_THEME_FIELDS = {f.name for f in fields(Theme)}


def _theme_from_toml(text: str, origin: str) -> Theme:
    data = tomllib.loads(text)
    unknown = set(data) - _THEME_FIELDS
    if unknown:
        raise ValueError(f"{origin}: unknown theme key(s) {', '.join(sorted(unknown))}")
    if "name" not in data or "primary" not in data:
        raise ValueError(f"{origin}: a theme needs at least 'name' and 'primary'")
    return Theme(**data)


def _shipped_themes():
    """The shipped themes: the installed ``emir_console.themes``, or ``themes/`` in a checkout.

    The top-level ``themes/`` folder is installed as ``emir_console.themes``;
    running from a source tree (tests, a developer's checkout) imports
    ``emir_console`` from the tree, where the folder sits beside it instead.
    """
    try:
        return resources.files("emir_console.themes")
    except (ModuleNotFoundError, TypeError):
        checkout = Path(__file__).resolve().parent.parent / "themes"
        return checkout if checkout.is_dir() else None


def load_themes(user_dir: Path | None = None) -> tuple[list[Theme], list[str]]:
    """(loaded themes, messages for files that failed)."""
    loaded: list[Theme] = []
    failed: list[str] = []
    sources: list[tuple[str, str]] = []
    package = _shipped_themes()
    if package is None:
        failed.append("the project's themes are missing from this installation")
    else:
        for entry in sorted(package.iterdir(), key=lambda e: e.name):
            if entry.name.endswith(".toml"):
                sources.append((entry.name, entry.read_text(encoding="utf-8")))
    user_dir = user_dir or default_config_path().parent / "themes"
    if user_dir.is_dir():
        for path in sorted(user_dir.glob("*.toml")):
            try:
                sources.append((str(path), path.read_text(encoding="utf-8")))
            except OSError as exc:
                failed.append(f"{path}: {exc.strerror or exc}")
    for origin, text in sources:
        try:
            loaded.append(_theme_from_toml(text, origin))
        except (ValueError, TypeError, tomllib.TOMLDecodeError) as exc:
            failed.append(f"theme {origin}: {exc}")
    return loaded, failed


def ui_state_path() -> Path:
    return default_config_path().parent / "ui.toml"


def remembered_theme(path: Path | None = None) -> str | None:
    path = path or ui_state_path()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return None
    theme = data.get("theme")
    return theme if isinstance(theme, str) else None


def remember_theme(name: str, path: Path | None = None) -> None:
    path = path or ui_state_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f'theme = "{name}"\n', encoding="utf-8")
    except OSError:
        pass  # remembering is a convenience; never fail the console for it
