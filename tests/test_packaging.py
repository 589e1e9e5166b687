"""ament_python packaging: colcon build, then find every node the way ``ros2 run`` does.

``ros2 run <pkg> <exe>`` resolves ``get_package_prefix(pkg)`` through the ament index
(``share/ament_index/resource_index/packages/<pkg>`` under a prefix on
``AMENT_PREFIX_PATH``), then runs ``<prefix>/lib/<pkg>/<exe>`` if it is an executable
file. This test builds the workspace with colcon from the package index into a temporary
directory and checks exactly that contract, plus the console scripts of the venv.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

NODES = {
    "sim_plant": ["plant_node"],
    "rcrid_nodes": [
        "controller_node", "excitation_node", "recorder_node", "player_node",
        "identification_node", "rcrid",
    ],
}


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory, repo_root: Path) -> Path:
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        pytest.fail(f"colcon not installed in the venv ({colcon}); run `make venv`")
    work = tmp_path_factory.mktemp("colcon")
    ws = work / "ws"
    (ws / "src").mkdir(parents=True)
    for pkg in NODES:  # same layout as ros_ws/src: links to the packages
        os.symlink(repo_root / pkg, ws / "src" / pkg)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run(
        [str(colcon), "build", "--base-paths", "src", "--build-base", "build",
         "--install-base", "install", "--event-handlers", "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    yield ws / "install"
    shutil.rmtree(work, ignore_errors=True)


def _ros2_run_lookup(install: Path, package: str, executable: str) -> Path:
    """Replicate ros2run.api.get_executable_path with ament_index_python."""
    code = (
        "import os, sys\n"
        "from ament_index_python.packages import get_package_prefix\n"
        "prefix = get_package_prefix(sys.argv[1])\n"
        "path = os.path.join(prefix, 'lib', sys.argv[1], sys.argv[2])\n"
        "assert os.path.isfile(path) and os.access(path, os.X_OK), path\n"
        "print(path)\n"
    )
    prefixes = os.pathsep.join(str(install / p) for p in NODES)
    env = dict(os.environ, AMENT_PREFIX_PATH=prefixes)
    out = subprocess.run([sys.executable, "-c", code, package, executable], env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return Path(out.stdout.strip())


@pytest.mark.parametrize(("package", "executable"),
                         [(p, e) for p, exes in NODES.items() for e in exes])
def test_ros2_run_finds_every_node(colcon_install: Path, package: str, executable: str):
    marker = colcon_install / package / "share" / "ament_index" / "resource_index" / "packages" / package
    assert marker.is_file(), f"ament index marker missing: {marker}"
    path = _ros2_run_lookup(colcon_install, package, executable)
    assert path == colcon_install / package / "lib" / package / executable
    assert os.access(path, os.X_OK)


def test_share_has_launch_config_and_package_xml(colcon_install: Path):
    share = colcon_install / "rcrid_nodes" / "share" / "rcrid_nodes"
    assert (share / "package.xml").is_file()
    assert sorted(p.name for p in (share / "launch").glob("*.launch.py")), "no launch files installed"
    assert (share / "config" / "default_plan.yaml").is_file()
    assert (colcon_install / "sim_plant" / "share" / "sim_plant" / "package.xml").is_file()


def test_installed_cli_runs_from_the_install_tree(colcon_install: Path):
    # what `ros2 run rcrid_nodes rcrid --help` executes after sourcing install/setup.bash
    cmd = f"source {colcon_install}/setup.bash && {colcon_install}/rcrid_nodes/lib/rcrid_nodes/rcrid --help"
    out = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "experiment" in out.stdout


def test_console_scripts_in_venv():
    bindir = Path(sys.executable).parent
    for exes in NODES.values():
        for exe in exes:
            assert os.access(bindir / exe, os.X_OK), f"{exe} missing from {bindir}"
