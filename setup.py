"""The one compiled part of safelearn: the one-pose IK (safelearn/learners/_single.c).

Everything else is in pyproject.toml. The extension is optional: where it does not
build, learners/single.py runs the same algorithm in Python.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("safelearn.learners._single", ["safelearn/learners/_single.c"],
                             extra_compile_args=["-O2"], optional=True)])
