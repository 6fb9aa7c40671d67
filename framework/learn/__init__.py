"""Learned models: training data from meshes, small detectors trained in torch, inference through ONNX Runtime.

:mod:`posekit.learn.data` generates the cut-and-paste training images of paper 000 §III-A
(numpy and OpenCV only). Training needs the ``learn`` extra (torch); inference needs only
onnxruntime. Importing this package imports neither.
"""
