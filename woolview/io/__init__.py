"""Image loading, dataset discovery and exports."""

from .dataset import DatasetPair, dataset_pair_for, discover_dataset, find_pair_in_folder, find_pairs
from .images import as_rgb8, load_image, load_pair, pair_from_arrays, save_image, validate_pair

__all__ = [
    "DatasetPair",
    "as_rgb8",
    "dataset_pair_for",
    "discover_dataset",
    "find_pair_in_folder",
    "find_pairs",
    "load_image",
    "load_pair",
    "pair_from_arrays",
    "save_image",
    "validate_pair",
]
