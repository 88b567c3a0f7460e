"""One frame's fit, as the paper builds it:

    objective.py  the energy E = l_skin E_skin + l_outside E_outside + l_fit E_fit + l_cpl E_cpl + l_prior E_prior,
                  each term beside its weighting (geodesic E_fit weights, coupling part factors, prior sigmas)
    init.py       every way a frame's first state is found (previous frame, given joints, automatic)
    frame.py      the Levenberg-Marquardt stages (globals, then globals + free-form template) and `FrameFit`
    stages.py     the paper's stages on a frame: `register_frame`, `fit_fusion_mesh`, `refine_frame`
    terms.py      residuals and analytic Jacobians of each term
    solver.py     the structured Gauss-Newton step (Schur complement, one sparse Cholesky for x, y, z)
"""
