"""Campaigns: many real bench runs (grid and sampled axes) on Dask distributed, resumable.

``spec`` reads the campaign file, ``bench`` is the task a worker runs (one real bench),
``engine`` talks to Dask, ``table`` keeps the result table, ``report`` the statistics and
plots, ``command`` the ``dualarm-hil campaign`` command. The target never imports this.
"""
