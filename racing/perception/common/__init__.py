"""The shared core of perception: the encoder, the training loop, checkpoints, the dataset and its collection."""
