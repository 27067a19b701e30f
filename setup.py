"""ament_python build of the navscore_ros package (colcon builds it; see README.md and docs/ros2_setup.md).

Executables: every ``navscore_ros/ros/nodes/<name>_node.py`` that defines ``main()`` becomes the console
script ``<name>_node`` in ``lib/navscore_ros/`` (so ``ros2 run navscore_ros <name>_node`` works in a real
ROS install, and ``make run NODE=<name>_node`` on the PyPI setup). Adding a node = adding such a file and
re-running ``make setup`` (or ``colcon build``); nothing in this file changes. ``navscore`` (the CLI) is
installed there too. Data files (config/, checkpoints/, launch/) go to ``share/navscore_ros/``, where
``navscore_ros/foundation/paths.py`` finds them when the package is not a symlink into this checkout.
"""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = "navscore_ros"
HERE = Path(__file__).resolve().parent


def node_executables() -> list[str]:
    """Console scripts for the node modules that exist in this checkout (``*_node.py`` with ``def main(``)."""
    scripts = []
    for path in sorted((HERE / package_name / "ros" / "nodes").glob("*_node.py")):
        if "\ndef main(" in path.read_text(encoding="utf-8"):
            scripts.append(f"{path.stem} = {package_name}.ros.nodes.{path.stem}:main")
    return scripts


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, f"{package_name}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", sorted(glob("config/*.yaml"))),
        (f"share/{package_name}/config/scorer", sorted(glob("config/scorer/*.yaml"))),
        (f"share/{package_name}/config/experiments", sorted(glob("config/experiments/*.yaml"))),
        (f"share/{package_name}/launch", sorted(glob("launch/*.launch.py"))),
        # what the nodes load by default (navscore_ros/foundation/paths.py finds them here in a plain, non-symlink install)
        (f"share/{package_name}/checkpoints/planners", sorted(glob("checkpoints/planners/*"))),
        (f"share/{package_name}/checkpoints/scorers", sorted(glob("checkpoints/scorers/*"))),
    ],
    install_requires=["setuptools"],
    # `navscore dataset build --executor ray`: pip install 'ray==2.61.0' (not in requirements.txt; tested with it)
    extras_require={"ray": ["ray==2.61.0"]},
    zip_safe=False,
    maintainer="navscore maintainers",
    maintainer_email="navscore@example.com",
    description="Learned trajectory scoring on frozen planners (rclpy nodes + ROS-free core)",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"navscore = {package_name}.cli:main", *node_executables()]},
)
