"""Studies at scale: ``fcls sweep`` (spec, points, executors, results table, report).

- :mod:`~fcls_cli.sweep.spec`: the study's specification and its points;
- :mod:`~fcls_cli.sweep.plants`: plant draws from an identified ``PARAMS.toml``;
- :mod:`~fcls_cli.sweep.worker`: one point simulated and reduced in the worker;
- :mod:`~fcls_cli.sweep.executors`: local processes or a Dask cluster;
- :mod:`~fcls_cli.sweep.store`: the journal (resume) and the results table;
- :mod:`~fcls_cli.sweep.report`: ``STUDY/report.html``;
- :mod:`~fcls_cli.sweep.run`: the driver behind ``fcls sweep``;
- ``python -m fcls_cli.sweep.bench``: points per minute, local pool and Dask.
"""
