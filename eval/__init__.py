"""The evaluation suite: surface and landmark metrics, the BUFF and INRIA protocols, plots, heat maps and reports.

`eval` imports the method (`toolkit`), never the other way round: only the command line and its
applications (`toolkit/cli.py`, `toolkit/apps/`) use both. Benchmarks of speed and accuracy are
commands in `eval/bench/`.
"""
