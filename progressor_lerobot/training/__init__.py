"""Training of the reward models: corpora, triplet sampling, augmentations, objectives."""
