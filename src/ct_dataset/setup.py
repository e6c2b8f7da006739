import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ct_dataset"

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
    description=("Contact-series datasets: layout, an incremental build on Ray (one machine or a cluster), "
                 "and a store with a reader for training loops."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ct-dataset = ct_dataset.cli:main",
        ],
    },
)
