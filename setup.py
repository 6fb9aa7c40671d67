"""Maps the repository folders to import names: framework/ -> posekit, plugins/ -> posekit.plugins,
models/ (the shipped ONNX models, data) -> posekit.models."""

from setuptools import find_packages, setup

packages = (
    ["posekit"]
    + [f"posekit.{p}" for p in find_packages("framework")]
    + ["posekit.plugins"]
    + [f"posekit.plugins.{p}" for p in find_packages("plugins")]
    + ["posekit.models"]
)

setup(packages=packages, package_dir={"posekit": "framework", "posekit.plugins": "plugins", "posekit.models": "models"})
