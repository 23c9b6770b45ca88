"""Helpers for the tests of outputs on disk (no ROS)."""

from pathlib import Path


def snapshot(folder: str) -> dict[str, bytes]:
    """Every file under ``folder`` (bag directories included) by relative path."""
    root = Path(folder)
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}
