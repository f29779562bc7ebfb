"""Where the package's data lives."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ASSETS = ROOT / "assets"
ARM_URDF = ASSETS / "arm7" / "arm7.urdf"
SCENARIOS = ROOT / "scenarios"
RECORDINGS = ROOT / "recordings"
STATIC = Path(__file__).resolve().parent / "static"
