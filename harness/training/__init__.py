"""Training: the one loop (adaptation and pretraining), its checkpoints, and pretrained-backbone caching."""
