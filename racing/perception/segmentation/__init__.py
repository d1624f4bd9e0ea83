"""The segmenter: SegNet per-pixel surface classes, with cross-entropy or severity-aware Wasserstein losses."""
