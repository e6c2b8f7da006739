import xml.etree.ElementTree as ET
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ct"

setup(
    name=package_name,
    version=ET.parse(Path(__file__).with_name("package.xml")).findtext("version"),  # from VERSION
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Contact Tracing maintainers",
    maintainer_email="maintainers@contact-tracing.invalid",
    description="Bringup for Contact Tracing: launch files, parameter files and plain entry points.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ct-demo = ct.demo:main",
            "ct-scan-rig = ct.run:scan_rig",
            "ct-keystore = ct.keystore:main",
        ],
    },
)
