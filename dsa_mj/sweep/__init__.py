"""Many runs of one experiment on dask.distributed: the spec, the runs, parquet results, the report."""
