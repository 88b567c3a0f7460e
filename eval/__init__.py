"""The evaluation suite: surface and landmark metrics, the BUFF and INRIA protocols, plots, heat maps and reports.

`eval` imports `toolkit`; `toolkit` never imports `eval`.
"""
