import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ct_eval"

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
    description=("Evaluation of Contact Tracing: synthetic manipulations with known truth, accuracy metrics and every "
                 "stage's benchmark."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ct-bench = ct_eval.bench:main",
            "ct-bench-mesh = ct_eval.bench_mesh:main",
            "ct-bench-interpolate = ct_eval.bench_interpolate:main",
            "ct-bench-interpolation-node = ct_eval.bench_interpolation_node:main",
            "ct-bench-capture = ct_eval.bench_capture:main",
            "ct-bench-reconstruct = ct_eval.bench_reconstruct:main",
            "ct-bench-robot = ct_eval.bench_robot:main",
            "ct-bench-dataset = ct_eval.bench_dataset:main",
            "ct-bench-soak = ct_eval.bench_soak:main",
        ],
    },
)
