"""``colcon build`` of the whole repository in a workspace, as on a robot: both packages
(creps_ros, ament_python at the top; creps_ros_interfaces, ament_cmake, nested) build
with this environment's tools, and the installed console scripts start and answer."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from std_srvs.srv import SetBool

from creps_ros.safety.certificate import generate_key_file
from test.nodes.harness import REPO, RosDriver, next_domain_id, node_env

pytestmark = pytest.mark.slow

#: interface package generation and compilation on 2 shared cores [s]
BUILD_TIMEOUT = 900


#: what a checkout holds besides its sources (when it is not a git checkout)
NOT_SOURCES = (".git", ".venv", "build", "install", "log", "out", "__pycache__",
               ".pytest_cache", ".ruff_cache", ".hypothesis", "*.egg-info")


def copy_sources(dest: Path) -> None:
    """The repository's files as a clone has them, plus any not yet committed."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO, capture_output=True) if shutil.which("git") else None
    if listed is None or listed.returncode != 0:  # not a git checkout: all but build products
        shutil.copytree(REPO, dest, ignore=shutil.ignore_patterns(*NOT_SOURCES))
        return
    for name in filter(None, listed.stdout.decode().split("\0")):
        src = REPO / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def console_scripts() -> list[str]:
    text = (REPO / "setup.py").read_text()
    return re.findall(r'"(\w+) = creps_ros\.[\w.]+:main"', text)


def sourced_env(ws: Path, base: dict[str, str]) -> dict[str, str]:
    """The environment after ``source install/setup.bash`` (what ``ros2 run`` sees)."""
    out = subprocess.run(["bash", "-c", "source install/setup.bash && env -0"], cwd=ws,
                         env=base, check=True, capture_output=True).stdout.decode()
    return dict(line.split("=", 1) for line in out.split("\0") if "=" in line)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / "creps_ros"
    copy_sources(src)
    venv = Path(sys.prefix)
    env = dict(os.environ, AMENT_PREFIX_PATH=str(venv), CMAKE_PREFIX_PATH=str(venv),
               PATH=f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    # a package inside another is not crawled: each is named as a base path
    build = subprocess.run(
        [str(venv / "bin" / "colcon"), "build", "--base-paths", "src/creps_ros",
         "src/creps_ros/interfaces", "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
         "-DBUILD_TESTING=OFF"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    assert "2 packages finished" in build.stdout, build.stdout[-2000:]
    return ws, env


def test_both_packages_install_with_every_console_script(workspace):
    ws, _ = workspace
    lib = ws / "install" / "creps_ros" / "lib" / "creps_ros"
    scripts = console_scripts()
    assert len(scripts) >= 10 and "learner" in scripts
    for name in scripts:
        assert os.access(lib / name, os.X_OK), f"{name} not installed in {lib}"
    share = ws / "install" / "creps_ros" / "share" / "creps_ros"
    assert (share / "package.xml").is_file() and (share / "config" / "learner.yaml").is_file()
    iface = ws / "install" / "creps_ros_interfaces"
    assert (iface / "share" / "creps_ros_interfaces" / "msg" / "GateVerdict.msg").is_file()
    assert list((iface / "lib").glob("libcreps_ros_interfaces__rosidl_typesupport_c.so"))


def test_installed_scripts_start_and_answer(workspace, tmp_path):
    ws, env = workspace
    domain = next_domain_id()
    run_env = sourced_env(ws, dict(env, **node_env(domain)))
    lib = ws / "install" / "creps_ros" / "lib" / "creps_ros"

    where = subprocess.run(
        [sys.executable, "-c", "import creps_ros, creps_ros_interfaces; "
         "print(creps_ros.__file__); print(creps_ros_interfaces.__file__)"],
        env=run_env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    assert all(line.startswith(str(ws / "install")) for line in where.stdout.split()), (
        where.stdout)

    helped = subprocess.run([str(lib / "bag_tool"), "--help"], env=run_env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=60)
    assert helped.returncode == 0 and "usage: bag_tool" in helped.stdout, helped.stderr

    # a node from its installed script, with its installed parameter file, answers a call
    config = ws / "install" / "creps_ros" / "share" / "creps_ros" / "config"
    key = generate_key_file(tmp_path / "gate.key")
    log = open(tmp_path / "flipper_controller.log", "w")  # closed below
    node = subprocess.Popen(
        [str(lib / "flipper_controller"), "--ros-args", "--params-file",
         str(config / "flipper_controller.yaml"), "-p", f"key_file:={key}"],
        env=run_env, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
    driver = RosDriver(domain)
    try:
        client = driver.node.create_client(SetBool, "/flipper_controller/enable")
        assert client.wait_for_service(timeout_sec=60), (
            (tmp_path / "flipper_controller.log").read_text())
        future = client.call_async(SetBool.Request(data=False))
        assert driver.pump(30.0, until=future.done)
        assert future.result().success
    finally:
        driver.close()
        node.terminate()
        try:
            node.wait(10)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
        log.close()
