"""Large studies: a spec of cases, run in batches on Dask, results in a Parquet dataset.

``spec`` reads and expands the YAML, ``cases`` runs a batch of cases (on a worker),
``engine`` is the one home of Dask, ``store`` the one home of pyarrow, ``runner`` ties them
together and ``summary`` reads the results back into tables and plot data.
"""
