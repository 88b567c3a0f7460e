"""Applications the command line runs on top of the method and the evaluation suite:
`undercloth demo` (demo.py) and `undercloth benchmark` (benchmark.py)."""
