"""Classifier worker service: one queryable per worker, batched onnxruntime inference."""
