"""ego3rt.data: any nuScenes-format root (real or synthetic) into training batches.

    cfg = load_run_config("tiny", ["data.dataroot=/path/to/root"])
    loader = build_loader(cfg, cfg.data.train_split, train=True, batch_size=2, workers=2)
    batch = next(iter(loader))          # Batch: images, cameras, boxes, labels, maps, ...
"""

from ego3rt.data.batch import Batch, Sample, collate
from ego3rt.data.config import DataConfig
from ego3rt.data.dataset import NuScenesDataset
from ego3rt.data.loader import build_loader

__all__ = ["Batch", "DataConfig", "NuScenesDataset", "Sample", "build_loader", "collate"]
