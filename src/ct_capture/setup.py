import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ct_capture"

setup(
    name=package_name,
    version=ET.parse(Path(__file__).with_name("package.xml")).findtext("version"),  # from VERSION
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Contact Tracing maintainers",
    maintainer_email="maintainers@contact-tracing.invalid",
    description=("Turntable (Dynamixel XM430) and RealSense D415 nodes, the Scan action recording ROS 2 bags, and a "
                 "simulated rig."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "turntable_node = ct_capture.turntable_node:main",
            "camera_node = ct_capture.camera_node:main",
            "scan_node = ct_capture.scan_node:main",
            "ct-bag-recover = ct_capture.bag_recover:main",
        ],
    },
)
