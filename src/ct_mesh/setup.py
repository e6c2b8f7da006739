import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ct_mesh"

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
    description=("Object meshes and annotated keyframes: loading, validation, identity, surface graphs and GL-free "
                 "rendering shared by every stage."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ct-make-objects = ct_mesh.objects:main",
            "ct-repair-mesh = ct_mesh.mesh:main",
        ],
    },
)
