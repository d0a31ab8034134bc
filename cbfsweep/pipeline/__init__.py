"""The pipeline: grids, the sweep engine (joblib, Dask), the training table, the gain models and
their held-out validation (docs/architecture.md)."""
