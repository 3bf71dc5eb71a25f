"""Parameter studies (``hil sweep``): many offline runs of one scenario, one results table.

``grid`` turns ``--set KEY=VALUES`` into the planned runs, ``runs`` is the task a worker
executes (scenario text + overrides + seed -> one flat row), ``results`` keeps the journal
and the table, ``figures`` draws the study, ``sweep`` is the command. The modules a worker
imports (``runs`` and what it needs) stay clear of matplotlib, pyarrow and dask.
"""
