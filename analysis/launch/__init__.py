"""analysis.launch: making runs. The ``searchtrack`` command line (cli.py), a team in this
process (run.py), one OS process per world and agent (orchestrator.py starts them,
processes.py is what each runs), many runs (study.py), what a run prints (progress.py) and
records of its versions (provenance.py), and the Python API over them (api.py).

The analysis of what runs leave behind (reports, figures, checks, replay) is the rest of
:mod:`analysis`; the measures a run or a study writes (:mod:`analysis.search`,
:mod:`analysis.plots`) are below this package, the command line above everything.
"""
