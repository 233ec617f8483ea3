"""``auv-servo sweep``: plans, engines (in-process, Dask), per-run metrics, verdicts, tables,
plots."""
