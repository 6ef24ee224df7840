"""The batch workflow: command line, configuration and (later) the Dask task graph."""
