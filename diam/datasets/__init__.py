"""Offline datasets: HDF5 format, trajectory view, filters, weighted sampling."""

from diam.datasets.filters import check_cost_limits, safe_mask, safe_top_mask, top_fraction_mask
from diam.datasets.format import DatasetWriter, OfflineDataset, load_dataset, save_dataset
from diam.datasets.sampler import WeightedTransitionSampler
from diam.datasets.trajectories import Trajectories, discounted_to_go, normalize_return
from diam.datasets.weights_file import dataset_fingerprint, load_weights, save_weights

__all__ = [
    "DatasetWriter",
    "OfflineDataset",
    "Trajectories",
    "discounted_to_go",
    "WeightedTransitionSampler",
    "check_cost_limits",
    "dataset_fingerprint",
    "load_dataset",
    "load_weights",
    "normalize_return",
    "safe_mask",
    "safe_top_mask",
    "save_dataset",
    "save_weights",
    "top_fraction_mask",
]
