"""Shared test helpers: the shared folder beside the checkout, and the offline Menagerie arms."""

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
SHARED_TABLES = SHARED / "paper" / "tables.json"
"""The transcription in the shared folder beside the checkout (absent in a user's clone)."""
MENAGERIE = SHARED / "menagerie"
"""Seven mesh-free Menagerie arms for offline tests (absent in a user's clone)."""
ARMS = (
    "franka_emika_panda",
    "kuka_iiwa_14",
    "kinova_gen3",
    "ufactory_xarm7",
    "universal_robots_ur5e",
    "universal_robots_ur10e",
    "ufactory_lite6",
)
"""The shipped arms, by Menagerie name."""


def arms_skip_reason() -> str | None:
    """Why the Menagerie arms cannot be tested here, or None."""
    try:
        import mujoco_menagerie  # noqa: F401
        import pinocchio  # noqa: F401
    except ImportError as exc:
        return f"the 'arms' extra is not installed ({exc.name}): pip install -e '.[arms]'"
    if not os.environ.get("MENAGERIE_ROOT") and not MENAGERIE.is_dir():
        return f"no MENAGERIE_ROOT and no offline copy at {MENAGERIE}"
    return None


@pytest.fixture()
def menagerie(monkeypatch):
    """Point the Menagerie package at the offline copy (skip when the arms cannot be loaded)."""
    why = arms_skip_reason()
    if why:
        pytest.skip(why)
    if not os.environ.get("MENAGERIE_ROOT"):
        monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE))
    return MENAGERIE
