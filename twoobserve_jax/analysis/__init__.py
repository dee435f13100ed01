"""Reading results: statistics, the report of a result directory, and figures.

``statistics`` has the moving averages, IQM / mean / median with bootstrap intervals and the
settling point; ``report`` turns a result directory into tables and curves; ``plots`` draws
figures from arrays. It imports ``files`` and ``options`` only, and no JAX: a reader's
machine needs none to look at results.
"""
