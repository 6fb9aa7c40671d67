"""posekit's shipped ONNX models, as data: ``<scenario>/<kind>/model.onnx`` + ``model.json``.

Pipelines name them ``models/<scenario>/<kind>``; :func:`posekit.learn.runtime.resolve_model_path`
finds them here when no such path exists relative to the working directory.
"""
