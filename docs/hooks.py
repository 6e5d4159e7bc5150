"""mkdocs hook: serve the shipped agents' figures (``models/*.png``) beside the pages, so the
training page shows them without keeping a second copy in ``docs/``."""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent


def on_files(files, config):  # noqa: ANN001, ANN201 - mkdocs' hook signature
    for png in sorted((ROOT / "models").rglob("*.png")):
        files.append(File(str(png.relative_to(ROOT)), str(ROOT), config["site_dir"], config["use_directory_urls"]))
    return files
