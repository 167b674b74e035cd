"""Paths shared by the tests: the repository, its committed tiny fixtures, the full-width
fixtures (MMGCN_FIXTURES, default ../shared/fixtures beside the repository) and the CLI."""

import os
import subprocess
import sys
from pathlib import Path

TRAINING = Path(__file__).resolve().parents[1]
REPO = TRAINING.parent
sys.path.insert(0, str(TRAINING))
TINY = REPO / "tests" / "fixtures" / "tiny"
FIXTURES = Path(os.environ.get("MMGCN_FIXTURES", REPO.parent / "shared" / "fixtures"))


def fixture(name):
    """A full-width fixture path, or None (a failure under CI=true)."""
    p = FIXTURES / name
    if p.exists():
        return p
    if os.environ.get("CI") == "true":
        raise FileNotFoundError(f"CI=true and the fixture {p} is missing (set MMGCN_FIXTURES)")
    return None


def mmgcn(*args, check=True):
    """Runs the CLI (built in release mode first if needed) and returns the completed process."""
    cmd = ["cargo", "run", "--release", "--quiet", "--", *map(str, args)]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                       env={**os.environ, "XDG_RUNTIME_DIR": os.environ.get("XDG_RUNTIME_DIR", "/tmp")})
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
    return p
