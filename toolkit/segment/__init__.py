"""Skin/garment segmentation of scans on their registered templates (BUFF supplementary, section 2).

- `appearance.fit_appearance(first_scan, template_vertices, groups, spec) -> Appearance`: colour GMM
  (hue-safe HSV, modes by a BIC elbow) with skin and garment classes; `Appearance.save`, `load_appearance`.
- `prior.semantic_prior(model, spec) -> (N, 4)` label costs from the body model's semantic groups.
- `frame.segment_frame(scan, template_vertices, faces, appearance, prior_costs, spec) -> Segmentation`
  (vertex_labels (N,), point_labels (P,)): Potts MRF on the template mesh, labels carried to scan points.
- `mrf.alpha_expansion(unary, edges, weights) -> MRFResult`: the solver, one PyMaxflow cut per move.
- `sequence.segment_sequence(...)`: `undercloth segment` (labels, appearance model, preview PNG).

Labels: 0 skin, 1 upper garment, 2 lower garment, 3 further garments; settings in the data spec's
`segmentation` section.
"""
