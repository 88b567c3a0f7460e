# INRIA: Yang et al., ECCV 2016: wide and layered clothing, no texture, mocap markers (not shipped).
# No colour: the registration labels every scan point cloth (the paper's l_skin = 0), so the body stays
# inside wide clothing; skin is then found from geometry and time (toolkit.segment.geometric: where the
# scan hugs the registered body in most frames and does not slide), and E_skin (l_skin = 100, as for
# BUFF) acts on it in fusion and refinement. l_fit = 1 for wide clothing.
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
weights: {skin: 100, outside: 100, fit: 1, cpl: 1, prior: 0.1, joints: 100}
# the registration had no skin to align head, hands and feet by: the refinement moves the pose as well;
# BUFF's E_detail is left out (not measured on wide clothing, where the cloth's shape is not the body's)
refine: {skin_factor: 10, free_pose: true, detail: 0}
# legs under a skirt or wide trousers: the landmarks give the joints' positions, not the twist of thigh and
# shin about their axes; near-hinge knees and ankles (flexion about x free, the other axes held) let the
# hip-knee-ankle plane and the foot fix it (synthetic wide_walk and wide_spin: leg markers 31 -> 23 and
# 16 -> 11 mm)
solver:
  # a skirt seen from below shows its inside, whose normals face the legs: by the tangent-plane test the
  # legs are then "outside" that cloth and E_outside dragged thigh vertices up to 6 cm towards it; cloth
  # facing away from a body vertex is no cloth over it (synthetic wide, legs' markers: registration
  # 15.6 -> 12.9 mm, detailed 14.2 -> 13.0 mm)
  cloth_normal_min_dot: 0.0
  # BUFF's E_fit floor on the feet (and its second fusion start, below) is not measured on untextured data
  fit_weight_floor: {}
  pose_prior_axis_sigma:
    left_knee: [0.3, 0.02, 0.02]
    right_knee: [0.3, 0.02, 0.02]
    left_ankle: [0.3, 0.05, 0.05]
    right_ankle: [0.3, 0.05, 0.05]
# the landmarks are smoothed over frames (a locally linear fit, Gaussian weights, 25 ms): their frame-to-frame
# jitter otherwise bends the spine and twists hidden legs (synthetic wide_walk: registration landmark error
# 25.3 -> 17.5 mm); a line, not a mean, so that the first and last frames do not lag behind a moving foot
# (synthetic wide: detailed landmark error 11.4 -> 10.9 mm)
initialisation: {landmarks: true, smooth_s: 0.025}
# wide clothing swings: the more frames unposed into the fusion scan, the closer its inner envelope to the
# body (every frame of a 20 fps selection instead of one every 1/3 s; synthetic wide, 0.5 s, every third
# frame: 10 frames instead of 2, detailed landmark error 12.4 -> 11.6 mm)
# E_detail in the fusion mesh left out as in the refinement (BUFF's fusion.detail)
fusion: {sample_period_s: 0.05, start_shapes: [registrations], detail: 0}
eval:
  metric: landmark_to_body
  bidirectional: false
  units_out: mm
  heatmap_max_mm: 30
  correspondence_sets: 10
  landmark_thresholds_mm: [0, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
  paper: {}
