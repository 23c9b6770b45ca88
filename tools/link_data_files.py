"""Install setup.py's data_files into a prefix as symlinks (for the editable install).

setuptools' PEP 660 editable install (`pip install -e .`) skips `data_files`
(pypa/setuptools#3399), so package.xml, the ament index marker and config/ would be missing from
<prefix>/share and `ament_index_python` could not find fe_strategy_ros. This links each file
instead, like colcon's --symlink-install: edits in the repo show at once.

Usage: python tools/link_data_files.py REPO PREFIX
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def data_files(repo: Path) -> list[tuple[str, list[str]]]:
    """Return setup.py's data_files (setup() is run only up to option parsing)."""
    import setuptools  # noqa: F401  (provides distutils on Python >= 3.12)

    # isort: split
    from distutils.core import run_setup

    cwd = os.getcwd()
    os.chdir(repo)
    try:
        dist = run_setup("setup.py", stop_after="init")
    finally:
        os.chdir(cwd)
    return list(dist.data_files or [])


def link(repo: Path, prefix: Path) -> list[Path]:
    """Symlink every data file under prefix; drop stale links into repo. Returns the links."""
    made: list[Path] = []
    entries = data_files(repo)
    for target_dir, files in entries:
        for name in files:
            src = (repo / name).resolve()
            dst = prefix / target_dir / Path(name).name
            dst.parent.mkdir(parents=True, exist_ok=True)
            if dst.is_symlink() and dst.resolve() == src:
                made.append(dst)
                continue
            if dst.is_symlink() or dst.exists():
                dst.unlink()
            dst.symlink_to(src)
            made.append(dst)
    # Links left from an earlier run whose file left data_files (renamed or deleted config).
    keep = set(made)
    repo_str = str(repo.resolve()) + os.sep
    roots = {prefix.joinpath(*Path(t).parts[:2]) for t, _ in entries}
    for root in roots:
        for path in root.rglob("*"):
            if path.is_symlink() and path not in keep and os.readlink(path).startswith(repo_str):
                path.unlink()
    return made


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    repo, prefix = Path(argv[1]).resolve(), Path(argv[2])
    for dst in link(repo, prefix):
        print(f"{dst} -> {os.readlink(dst)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
