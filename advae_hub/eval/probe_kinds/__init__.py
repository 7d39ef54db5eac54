"""The built-in probes of ``evaluate``, one module each, registered in the order they run (see ``..stages``)."""

from . import selection, transfer, knn, leakage, relation_probe, tsne  # noqa: F401, I001  (order = run order)
