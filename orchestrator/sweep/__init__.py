"""Parameter studies: designs, the per-case worker, the result table, plots, Dask execution."""
