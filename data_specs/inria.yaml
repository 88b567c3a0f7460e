# INRIA: Yang et al., ECCV 2016: wide and layered clothing, no texture, mocap markers (not shipped).
# Every scan point is cloth (no colour to segment), so l_skin = 0; l_fit = 1 for wide clothing.
extends: buff
name: INRIA
description: untextured scan sequences in wide and layered clothing with mocap markers
units: mm  # the real release's units and frame rate are not confirmed here; dataset.json overrides
fps: 60
colour: false
subjects: {}
garments:
  wide: skirt or dress, wide trousers
  layered: two layers, a loose coat
actions: [walk, spin, knee]
# joints: the given landmarks (init_joints.npz) initialise every frame's pose and a landmark term holds
# it (weighted like E_outside; without it the cloth terms alone let the legs wander into a skirt).
weights: {skin: 0, outside: 100, fit: 1, cpl: 1, prior: 0.1, joints: 100}
initialisation: {landmarks: true}
eval:
  metric: landmark_to_body
  bidirectional: false
  units_out: mm
  correspondence_sets: 10
  landmark_thresholds_mm: [0, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
  paper: {}
