"""Single-frame fit: energy terms, the structured Gauss-Newton solver and `fit_frame`."""
