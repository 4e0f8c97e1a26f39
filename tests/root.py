"""The checkout the suite tests (the folder with ``pyproject.toml``)."""

from pathlib import Path

ROOT = next(p for p in Path(__file__).resolve().parents if (p / "pyproject.toml").is_file())
