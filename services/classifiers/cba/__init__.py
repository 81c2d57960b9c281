"""CBA-I and CBA-II, the cluster-based approaches of Krishna & Kalra (2002) §2.3-2.4."""

from .classifier import (
    Cba1Classifier,
    Cba1Config,
    Cba2Classifier,
    Cba2Config,
    Stages,
    cba1_analyse,
    cba1_stages,
    cba2_analyse,
    cba2_labels,
    cba2_stages,
)
from .classify import ClassifyConfig, ClusterReport, classify_cluster, decouple, pemd_time
from .clus import ClusConfig, ClusResult, KdTreeSearch, NaiveSearch, cba1_clus
from .gk import GkConfig, GkResult, gustafson_kessel
from .merging import CcmConfig, UnionFind, merge_compatible
from .reassign import ReassignConfig, reassign
from .stats import ClusterStats, cluster_stats, clusters_from_labels

__all__ = [
    "Cba1Classifier",
    "Cba1Config",
    "Cba2Classifier",
    "Cba2Config",
    "CcmConfig",
    "ClassifyConfig",
    "ClusConfig",
    "ClusResult",
    "ClusterReport",
    "ClusterStats",
    "GkConfig",
    "GkResult",
    "KdTreeSearch",
    "NaiveSearch",
    "ReassignConfig",
    "Stages",
    "UnionFind",
    "cba1_analyse",
    "cba1_stages",
    "cba1_clus",
    "cba2_analyse",
    "cba2_labels",
    "cba2_stages",
    "classify_cluster",
    "cluster_stats",
    "clusters_from_labels",
    "decouple",
    "gustafson_kessel",
    "merge_compatible",
    "pemd_time",
    "reassign",
]
