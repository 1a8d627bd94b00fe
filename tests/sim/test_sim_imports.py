"""Imports go one way: the skill interface knows no simulator; the pure sim modules know no PyBullet."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PURE = ("layout", "localization", "recognizer", "ambient", "forcetorque", "people", "speech_audio", "speech_calibration", "sphinx")


def imported(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_skill_interface_is_robot_agnostic():
    names = imported(REPO / "layers" / "control" / "skills.py")
    assert not names & {"sim", "pybullet", "pybullet_data", "zenoh", "mcap"}


def test_pure_sim_modules_take_no_physics_engine():
    for mod in PURE:
        names = imported(REPO / "sim" / f"{mod}.py")
        assert not names & {"pybullet", "pybullet_data", "random", "time", "subprocess", "shutil"}, mod
