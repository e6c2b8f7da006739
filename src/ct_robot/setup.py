import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ct_robot"

setup(
    name=package_name,
    # VERSION, via scripts/set_version.py
    version=ET.parse(Path(__file__).with_name("package.xml")).findtext("version"),
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["hands/*.xml", "hands/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Contact Tracing maintainers",
    maintainer_email="maintainers@contact-tracing.invalid",
    description="Simulated robot hands that follow the contact series: DLS tracker, PPO policy, hand_controller_node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hand_controller_node = ct_robot.node:main",
            "ct-robot-track = ct_robot.cli:track_main",
            "ct-robot-train = ct_robot.cli:train_main",
            "ct-robot-eval = ct_robot.cli:eval_main",
            "ct-robot = ct_robot.run:main",
        ],
    },
)
