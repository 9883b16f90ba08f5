"""Dataset adapters, one file each, found by name; each serves one sequence as `Scan`s.

Every adapter has `len`, `[i]` -> `Scan`, `frames` (numbers in order: the protocol's
"recent frames" count them), `positions` (N, 3), `scans` (the files, in frame order),
`format` (the point format of those files) and `directory`.
"""

from .apollo import ApolloSequence
from .boreas import BoreasSequence
from .kitti import DatasetError, KittiSequence, Scan

ADAPTERS = {"kitti": KittiSequence, "boreas": BoreasSequence, "apollo": ApolloSequence}


def open_sequence(dataset: str, root: str, sequence: str):
    """The sequence `sequence` of the dataset tree `root`, read by the adapter `dataset`."""
    if dataset not in ADAPTERS:
        raise DatasetError(f"unknown dataset '{dataset}': known datasets are {', '.join(ADAPTERS)}")
    return ADAPTERS[dataset](root, sequence)


__all__ = [
    "ADAPTERS",
    "ApolloSequence",
    "BoreasSequence",
    "DatasetError",
    "KittiSequence",
    "Scan",
    "open_sequence",
]
