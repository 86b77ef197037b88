"""The forecast service: an HTTP API over the trained models (``pipeline.serve.app``) with hot reload of the
warehouse's models (``pipeline.serve.store``), and the web map it serves. Started by ``python -m pipeline.serve``
(docs/serve.md)."""
