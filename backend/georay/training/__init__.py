"""Training on synthetic tiles: the tile sampler and the train loop (``georay train``)."""
