"""AEMOT streaming services over zenoh: source, tracker, classifier workers, sink, router, up.

See ``services/README.md``; wire format in ``schemas/``; deployment in ``deploy/README.md``.
"""
