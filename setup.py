"""Only what setup.cfg cannot say: its ``find:`` cannot name ``donkey_l2d.templates``, whose
files live in the top-level ``templates/`` folder (``package_dir`` in setup.cfg maps it), so
the packages are found here; everything else is in setup.cfg."""

from setuptools import find_packages, setup

setup(packages=[*find_packages(include=["donkey_l2d", "donkey_l2d.*"]), "donkey_l2d.templates"])
