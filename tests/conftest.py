"""Shared test helpers: the shared folder beside the checkout, and the offline Menagerie arms."""

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
SHARED_TABLES = SHARED / "paper" / "tables.json"
"""The transcription in the shared folder beside the checkout (absent in a user's clone)."""
MENAGERIE = SHARED / "menagerie"
"""Seven mesh-free Menagerie arms for offline tests (absent in a user's clone; MENAGERIE_ROOT wins)."""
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
LIGHT_WRIST = Path(__file__).resolve().parents[1] / "models" / "light_wrist_arm.xml"
"""The project's own six-joint arm with a light, frictional wrist (outside the shipped Menagerie set)."""


def arms_skip_reason() -> str | None:
    """Why the Menagerie arms cannot be tested here, or None."""
    try:
        import mujoco_menagerie  # noqa: F401
        import pinocchio  # noqa: F401
    except ImportError as exc:
        return f"the 'arms' extra is not installed ({exc.name}): pip install -e '.[arms]'"
    if not os.environ.get("MENAGERIE_ROOT") and not MENAGERIE.is_dir():
        from models.arms import MENAGERIE_HINT

        return f"no MENAGERIE_ROOT and no offline copy at {MENAGERIE}: {MENAGERIE_HINT}"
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


def _stable_rows(rows_or_folder) -> list[dict]:  # noqa: ANN001 - rows, or a study folder
    """Result rows as reproducible values: without the columns that time this machine
    (``bench.results.NONDETERMINISTIC``), NaN as ``'nan'`` (so that equal rows compare equal),
    sorted by run id. Given a study folder, its rows (``bench.study.store.read_table``)."""
    from bench.results import NONDETERMINISTIC

    if isinstance(rows_or_folder, (str, Path)):
        from bench.study.store import read_table

        rows_or_folder = read_table(Path(rows_or_folder)).to_pylist()

    def clean(v):  # noqa: ANN001, ANN202
        return "nan" if isinstance(v, float) and v != v else v

    rows = ({k: clean(v) for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows_or_folder)
    return sorted(rows, key=lambda r: r["run_id"])


@pytest.fixture(scope="session")
def stable_rows():
    """The function that makes result rows comparable across runs and engines (see ``_stable_rows``)."""
    return _stable_rows


def as_python(monkeypatch, *modules) -> None:  # noqa: ANN001
    """Run every kernel of ``modules`` from its Python source (numba's ``py_func``) for the test, so that a
    kernel they call can be replaced with ``monkeypatch.setattr(module, name, ...)`` (fault injection):
    a compiled kernel calls the compiled callees it was built with; a Python one looks its names up."""
    for mod in modules:
        for name, obj in list(vars(mod).items()):
            py = getattr(obj, "py_func", None)
            if py is not None and callable(py):
                monkeypatch.setattr(mod, name, py)


MPC_KERNELS = ("controllers.mpc.sample", "controllers.mpc.optimisers", "controllers.mpc.prediction")
"""The MPC's kernel modules whose dispatchers :func:`as_python` swaps for fault injection."""
