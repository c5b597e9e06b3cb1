"""analysis: figures, benchmarks, reports and the ``searchtrack`` command line.

Nothing else in the project imports this package; it imports the others.
"""
