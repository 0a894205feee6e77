"""Deployment: ONNX bundles of a trained run (:mod:`.bundle`), missions run with the numpy
robot runtime (:mod:`.runtime`) or onnxruntime against the environment (:mod:`.simulate`),
and the paper's embedded timing test (:mod:`.bench`)."""
