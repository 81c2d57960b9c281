"""Static/dynamic classifiers: one :class:`~services.classifiers.base.Classifier` interface,
the paper's four methods as siblings, all found through the ``dynobs.classifiers`` entry points.
"""
