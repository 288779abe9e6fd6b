"""package.xml declares what the code imports: every third-party top-level import of the
package, its launch file and its tests is a dependency of package.xml (a ROS package or
a rosdep key), or is named in its pip-only comment and pinned in requirements*.txt."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET

from test.nodes.harness import REPO

#: import name -> rosdep key, where the two differ
ROSDEP = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
          "matplotlib": "python3-matplotlib", "PIL": "python3-pil", "lz4": "python3-lz4",
          "zstandard": "python3-zstandard", "pytest": "python3-pytest",
          "hypothesis": "python3-hypothesis"}
#: import name -> pip distribution, for the packages without a rosdep key
PIP_ONLY = {"pybullet": "pybullet", "pybullet_utils": "pybullet", "octomap": "octomap-python",
            "mcap": "mcap", "mcap_ros2": "mcap-ros2-support", "cma": "cma", "ray": "ray",
            "cvxpy": "cvxpy-base", "rosbags": "rosbags"}


def _imports(*roots: str) -> set[str]:
    names = set()
    for root in roots:
        for path in (REPO / root).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    names |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names
            and n not in ("creps_ros", "test", "__future__")}


def _depends(kind: str) -> set[str]:
    root = ET.parse(REPO / "package.xml").getroot()
    return {e.text.strip() for e in root.iter() if e.tag in (kind, "depend") and e.text}


def _pip_comment() -> str:
    text = (REPO / "package.xml").read_text()
    return next(c for c in re.findall(r"<!--(.*?)-->", text, re.S) if "pip-only" in c)


def test_every_runtime_import_is_a_dependency():
    declared = _depends("exec_depend")
    pinned = "".join(p.read_text() for p in REPO.glob("requirements*.txt"))
    comment = _pip_comment()
    missing = []
    for name in sorted(_imports("creps_ros", "launch_scripts")):
        if name in PIP_ONLY:
            dist = PIP_ONLY[name]
            if dist not in comment or not re.search(rf"^{re.escape(dist)}==", pinned, re.M):
                missing.append(f"{name} (pip {dist}: in the comment and pinned)")
        elif ROSDEP.get(name, name) not in declared:
            missing.append(f"{name} ({ROSDEP.get(name, name)})")
    assert not missing, f"package.xml lacks: {missing}"


def test_every_test_import_is_a_test_or_runtime_dependency():
    declared = _depends("exec_depend") | _depends("test_depend")
    comment = _pip_comment()
    missing = [name for name in sorted(_imports("test"))
               if (PIP_ONLY[name] not in comment if name in PIP_ONLY
                   else ROSDEP.get(name, name) not in declared)]
    assert not missing, f"package.xml lacks the test dependencies {missing}"
