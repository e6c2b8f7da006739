"""Contact-series datasets: from a folder of recorded trials to one store a training loop reads.

| module | what |
|---|---|
| `layout` | the dataset folder: objects, trials (scan bags or keyframes, labels, events, notes), outputs |
| `files` | atomic writes, content hashes (output names), the stat cache of input hashes |
| `build` | `ct-dataset build`: plan by hashes, run reconstruct / interpolate as Ray tasks, report |
| `store` | the series store (index, meshes, one shard per trial) and its reader |
| `cli` | `ct-dataset init / add / set / build / info / export` |

`ct_dataset.open(path)` opens a dataset's store for reading (docs/dataset.md).
"""
from .store import Frame, PatchFrame, Store, StoreError, Trajectory, TrialSeries, open  # noqa: A004

__all__ = ["Frame", "PatchFrame", "Store", "StoreError", "Trajectory", "TrialSeries", "open"]
