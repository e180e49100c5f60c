"""The dataset format: shards, manifest, object library, splits and the torch Dataset.

``VisuoTactileDataset`` and ``ObjectLibrary`` (which need torch) are imported lazily, so the data
generator can write shards without loading torch.
"""

from vihope.data.manifest import (DatasetWriter, read_manifest, read_objects, shard_file_name,
                                  write_objects)
from vihope.data.shards import REQUIRED_KEYS, SPLITS, read_shard, write_shard
from vihope.data.splits import held_out_object_split, trajectory_seeds

__all__ = ["DatasetWriter", "read_manifest", "read_objects", "shard_file_name", "write_objects",
           "REQUIRED_KEYS", "SPLITS", "read_shard", "write_shard", "held_out_object_split", "trajectory_seeds",
           "VisuoTactileDataset", "ObjectLibrary"]


def __getattr__(name: str):
    if name == "VisuoTactileDataset":
        from vihope.data.dataset import VisuoTactileDataset

        return VisuoTactileDataset
    if name == "ObjectLibrary":
        from vihope.data.library import ObjectLibrary

        return ObjectLibrary
    raise AttributeError(f"module 'vihope.data' has no attribute {name!r}")
