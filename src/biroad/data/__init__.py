"""Demonstration datasets: collection, the Zarr store, compositions, evaluation seeds, augmentations."""

from biroad.data.augment import mirror, swap_arms
from biroad.data.collection import CollectConfig, CollectReport, collect, resolve_tasks
from biroad.data.dataset import KeyposeDataset, collate, iter_batches, parse_composition, to_device
from biroad.data.seeds import SEED_RANGES, eval_episodes, seed_range
from biroad.data.store import SCHEMA_VERSION, DemoStore, StoreError, open_dataset, store_digest, store_path

__all__ = [
    "SCHEMA_VERSION",
    "SEED_RANGES",
    "CollectConfig",
    "CollectReport",
    "DemoStore",
    "KeyposeDataset",
    "StoreError",
    "collate",
    "collect",
    "eval_episodes",
    "iter_batches",
    "mirror",
    "open_dataset",
    "parse_composition",
    "resolve_tasks",
    "seed_range",
    "store_digest",
    "store_path",
    "swap_arms",
    "to_device",
]
