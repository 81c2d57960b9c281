"""Feature extractor service (paper §2.1.1): pure core (:mod:`services.features.core`) and node."""
