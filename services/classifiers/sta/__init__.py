"""STA, the spatio-temporal approach of Krishna & Kalra (2002) §2.1: fuzzy spatial classes,
vectors of occurrences of classes, an RPROP network and the post-processing of §2.1.1."""

from .classifier import DEFAULT_WEIGHTS, StaClassifier, StaConfig
from .fuzzy import FuzzyClass, FuzzyConfig
from .network import NumpyNet, WeightsError
from .voc import TemporalOrderExtractor, VocConfig

__all__ = [
    "DEFAULT_WEIGHTS",
    "FuzzyClass",
    "FuzzyConfig",
    "NumpyNet",
    "StaClassifier",
    "StaConfig",
    "TemporalOrderExtractor",
    "VocConfig",
    "WeightsError",
]
