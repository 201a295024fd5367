"""Shared test helpers: scenario files written into a temporary folder."""

from pathlib import Path

import pytest
import yaml


@pytest.fixture
def write_yaml(tmp_path: Path):
    """Write a mapping (or raw text) to ``tmp_path/name`` and return the path."""

    def write(name: str, content) -> Path:
        path = tmp_path / name
        path.write_text(content if isinstance(content, str) else yaml.safe_dump(content), encoding="utf-8")
        return path

    return write
