"""Training of the capturability classifier on labels from :mod:`capgen`.

Will hold the PyTorch datasets over the Parquet shards, the model, and the training loop with MLflow
tracking.
"""

__all__: list[str] = []
