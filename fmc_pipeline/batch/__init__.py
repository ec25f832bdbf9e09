"""The build farm: one source rig onto many targets (``fmc-pipeline batch``).

A layer above the pipeline: :mod:`.spec` reads a batch file into items, each a self-contained
run config; :mod:`.worker` runs one item with the same :func:`fmc_pipeline.pipeline.run` a
single config uses (keeping the prepared source per worker process); :mod:`.manifest` records
every finished item and decides what a re-run may skip; :mod:`.executors` runs items on a local
process pool or on Dask (imported only there); :mod:`.command` is what the CLI calls.
"""
