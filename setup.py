"""Package layout: drivers/, calibration/ and configs/ sit at the top of the repository (the
user's layout) but install inside the ``xcontrol`` namespace, never as generic top-level modules."""
from setuptools import find_packages, setup

_MAPPED = {"drivers": "xcontrol.drivers", "calibration": "xcontrol.calibration",
           "configs": "xcontrol.configs"}

packages = find_packages(include=["xcontrol", "xcontrol.*"])
package_dir = {"xcontrol": "xcontrol"}
for folder, name in _MAPPED.items():
    package_dir[name] = folder
    packages += [name] + [f"{name}.{sub}" for sub in find_packages(folder)]

setup(packages=packages, package_dir=package_dir)
