# BUFF: Zhang, Pujades, Black, Pons-Moll, CVPR 2017 (licence-gated; not shipped).
# Numbers from the paper's supplementary material (reference/buff-supplementary.txt).
name: BUFF
description: clothed 4D scan sequences of 6 subjects in two outfits and three motions, with minimally clothed ground truth
layout: buff
units: mm
fps: 60
colour: true
subjects:
  # Genders: 00032, 00096 male and 03223 female per public code for CAPE, which reuses these
  # BUFF subject ids (ICON's cape_gender table). 00005, 00057, 00114: not found in public
  # sources; give them in dataset.json ("subjects": {"00005": {"gender": "male"}}).
  "00005": {gender: null, note: gender not confirmed by a public source}
  "00032": {gender: male}
  "00057": {gender: null, note: gender not confirmed by a public source}
  "00096": {gender: male}
  "00114": {gender: null, note: gender not confirmed by a public source}
  "03223": {gender: female}
garments:
  shortlong: t-shirt and long pants
  shortshort: soccer outfit
actions: [tilt_twist_left, hips, shoulders_mill]
labels:
  0: skin
  1: upper garment
  2: lower garment
  3: further garments
weights: {skin: 100, outside: 100, fit: 3, cpl: 1, prior: 0.1}
# The all-cloth ablation labels every point cloth, so E_fit's weight field is uniform (no skin to decay
# from) and bare skin too is held by E_outside and E_fit alone. With E_outside 100 times E_fit (l_fit 1) the
# body sat below the scanner's noise on every bare part and E_fit's 5 mm scale let it stay 5-10 mm inside
# out-of-model bare arms; here the two weigh the same and E_fit's robust scale is about the noise's
# (all_cloth_solver): cloth within a few mm holds the body in the middle of the noise, cloth a centimetre
# away pulls little. Out of model 4.75 -> 4.41 and 4.53 -> 4.08 mm, in model 2.78 -> 2.49 and 2.44 -> 2.08
# (README, "Measured"); scales of 3-10 mm or weights of 30 drew the body into loose trousers.
# detail: E_detail in the ablation's fusion mesh too (and refine.detail's 0.5 in its refinement): the fusion
# mesh takes the cloth's short-scale shape (out-of-model bellies, muscles), the refinement keeps it
# (refine_cpl_template below). prior: E_prior 0.09 instead of 0.1; pose is held in the fusion mesh and the
# refinement holds pose and beta, so this loosens only the fusion mesh's beta ~ N(0, I), which lets the shape reach
# further to an out-of-model subject's thicker legs (numbers at all_cloth_refine_weights below).
all_cloth_weights: {fit: 10, outside: 10, detail: 0.5, prior: 0.09}
# Out of model the ablation's fusion mesh still sat at the inner edge of the bare forearms' and hands' points,
# 5-8 mm inside most of them (its shape, the same in every frame) beyond the 2 mm scale's reach: E_fit's scale is
# longer on the head, forearms and hands (fit_sigma_part_m; body parts the outfits leave bare, no labels): out of
# model 4.46 -> 3.79 and 4.08 -> 3.43 mm, in model 2.49 -> 2.28 and 2.07 -> 1.97 (README, "Measured"); the whole
# arms at 6 mm drew the upper arms into the sleeves, 15 / 8 / 6 mm the legs into long trousers in model.
# refine_cpl_template: with no skin to hold it, the refinement coupled to M(beta, 0) let the fusion mesh's
# personal shape sink back into the model's; it is coupled to the fusion mesh instead. detail_tight_m: no skin
# to keep E_detail off the fast-changing gap at cuffs, collars and waistbands; vertices with a smooth gap
# under 5 mm stand for skin there. With E_detail in the fusion: out of model 3.67 -> 3.46 and 3.40 -> 3.33 mm,
# in model 2.45 -> 2.17 and 2.02 -> 2.00 (README, "Measured").
# feet: bare in the t-shirt outfit, in tight socks in the soccer outfit; out of model the ablation's feet sat 4-6 mm
# inside the instep and heel. all_cloth_refine_weights: the refinement's E_fit and E_outside twice the fusion's
# (as the method's refinement multiplies l_skin) and half its E_detail (which drew the body out under the loose
# shorts' and trousers' folds in model). Together: out of model 3.39 -> 3.04 and 3.10 -> 2.89 mm, in model 2.20 ->
# 2.22 and 1.97 -> 1.96 (README, "All cloth: the feet's longer reach"). Then (main at 82693d3, whose own whole runs
# gave 3.00 / 2.77, 2.22 / 1.93 mm): the fusion mesh's shape prior 0.09 (all_cloth_weights.prior) and the
# refinement's E_detail 0.25 -> 0.15 (on top of the fusion mesh's 0.5; in model the legs under the shorts less
# drawn out) together: out of model 3.00 -> 2.92 and 2.77 -> 2.75 mm, in model 2.22 -> 2.12 and 1.93 -> 1.91
# (README, "All cloth: a looser shape prior, less per-frame detail"; the prior 0.08 and 0.07 2.98 / 2.73, 2.13 /
# 1.91 and 2.96 / 2.72, 2.22 / 1.91: the fusion mesh ends in one of a few minima). E_fit 11-12 alone, E_fit's scale
# 2.5-3 mm on the thighs or upper arms, 2.5 mm everywhere, or a looser E_cpl gained out of model but lost in model;
# the hands' E_cpl factor 3 gained a little (hands 1.84 -> 1.70 mm out of model) but takes the bare parts of
# tests/test_ablations.py's synthetic bodies, coupled to their true shape, further from the scan.
all_cloth_refine_weights: {fit: 20, outside: 20, detail: 0.15}
all_cloth_solver: {fit_sigma_m: 0.002, fit_sigma_part_m: {head: 0.004, forearms: 0.01, hands: 0.006, feet: 0.006},
                   refine_cpl_template: true, detail_tight_m: 0.005}
# E_detail in the refinement (toolkit.fit.detail): the body under cloth takes the cloth's shape at scales under
# solver.detail_smooth_m (5 cm): out-of-model detailed t-shirt and long pants 2.78 -> 2.12 mm, soccer outfit
# 2.42 -> 1.94, in model 1.83 -> 1.68 and 1.55 -> 1.41 (README, "Measured"). 0.75 since its smoothing scale is
# in metres and longer on the torso (solver.detail_smooth_part_m; README, "E_detail per body part"). 0.4 since the
# fusion mesh has E_detail too (fusion.detail below) and carries the shape the frames share: with 0.75 there
# the in-model t-shirt sequence lost (detailed 1.61 -> 1.66 mm, legs 2.80 -> 2.97), with 0.5 1.62, 0.45 1.615
refine: {skin_factor: 10, detail: 0.4}
solver:
  length_unit_m: 0.05
  sigma_m: [0.1, 0.05, 0.03]
  tau_m: 0.05
  fit_sigma_m: 0.005
  skin_reverse: 1.0
  max_vertex_dist_m: 0.1
  # E_detail leaves out the band within 2 cm of skin (cuffs, collars, waistbands: the gap changes fast there);
  # 8 cm was the setting while the geodesic distance from skin came out 9 cm too long (no band at all in effect);
  # with the true distance 8 and 4 cm left out most of the sleeves and the trousers' hems (out-of-model t-shirt
  # detailed 2.40 and 2.34 mm against 2.30 with 2 cm; README, "E_detail per body part")
  detail_skin_m: 0.02
  # the torso under a loose shirt: its personal shape (a belly, the chest, the back) shows through at longer scales
  # than the legs' and arms' muscles (README, "E_detail per body part")
  detail_smooth_part_m: {torso: 0.1}
  normal_min_dot: 0.3
  # E_skin's random subset of a scan's skin points. A warm start resets T_Est to T(beta), so the template sees
  # one frame's subset only, and 20000 of a ~100k-point scan left it following the subset's noise:
  # out-of-model naked registration 1.01 -> 0.94 mm with 40000, its fusion 1.09 -> 0.99, detailed 0.92 -> 0.84
  # (README, "Tracking large motions"); a warm frame about 0.13 s more CPU
  max_skin_points: 40000
  proxy_vertices: 2000
  globals_skin_points: 5000
  flip_skin_points: 3000
  cpl_vertex: 0.1
  cpl_part_factor: {head: 10, hands: 10, feet: 10}
  # socks hold the feet, far from any skin: out-of-model soccer outfit 2.46 -> 2.42 mm, underwear 1.32 -> 1.28
  # (feet 3.2-3.4 -> 2.9-3.1); 1.0 gave 2.38 / 1.24 but in-model soccer feet 1.78 -> 1.85 (README, "Measured")
  fit_weight_floor: {feet: 0.5}
  pose_prior_sigma: {default: 0.3}
  # the pose prior 1.5 times wider (0.45 rad) in an automatic cold start on skin- and cloth-labelled points: the
  # data terms are means over points, and under loose cloth the prior outweighed them (a clothed bent-forward
  # frame: the energy of the true body 0.538, of the cold fit 3.6 mm off 0.492, the pose prior 0.085 against
  # 0.055). Pose library, clothed cold starts 97.2% / 3.30 -> 100% / 2.86 mm; single frame, clothed 3.09 ->
  # 2.65 mm median (0.55 rad: 97.2% / 2.90 mm and 3.20). Warm starts and all-skin fits keep 0.3: with 0.45 in
  # every cold start the quick benchmark's in-model detailed bodies were 0.02-0.03 mm worse (its first frames
  # are all-skin cold starts), 0.01-0.16 with it in warm starts too (README, "The pose prior under loose cloth")
  cold_pose_prior_scale: 1.5
  # beyond a joint limit (solver.pose_search.limbs: no elbow or knee bends backwards) the pose prior
  # costs l_prior x (violation / joint_limit_sigma)^2
  joint_limit_sigma: 0.01
  iterations_flip: 4
  iterations_joints: 5
  pose_depth_stages: [3, 5, 8]
  iterations_globals: 8
  iterations_free: 3
  # a registration warm-started from the previous frame: 2 instead of 3 joint pose + template iterations
  # cut its time by about a fifth (see README, "Measured")
  iterations_free_warm: 2
  free_form_pose: true
  # false: warm-started registration 0.89 s instead of 1.12 s CPU a frame, but the quick benchmark's
  # detailed error 2.14 instead of 1.81 mm (the pose from the proxy stage alone is less exact)
  warm_free_form_pose: true
  damping: 0.001
  max_rotation_step: 3.0
  tolerance: 0.001
  blas_threads: 1
  # the cold-start pose search (toolkit.fit.pose_search); limits and grids are given for the left limbs
  # (the right ones mirrored), limb directions in the frame of the limb's parent (Y up, +Z front, +X left)
  pose_search:
    points: 500
    scan_points: 1000
    grid_cell_m: 0.02
    # body points this far behind skin are hidden by contact (a palm on the hip) and cost nothing:
    # naked hands on hips 0/3 -> 3/3 cold starts below 5 mm; without the 4 cm bound arms crossed in
    # front of the chest were put inside it (README, "cold starts in any pose")
    hidden_m: [0.015, 0.04]
    sigma_m: 0.03
    sigma_coarse_m: 0.08
    coverage_weight: 3.0
    explained_m: 0.02
    coverage_share: 0.25
    yaw_steps: 12
    pitch_deg: [0, 45, 80]
    drop_m: [0, 0.25, 0.5]
    back_m: [0, 0.15, 0.3]
    icp_steps: 6
    icp_reach_m: 0.1
    roots: 4
    root_refits: 32
    spine_pitch_deg: [-20, 0, 25, 50, 75]
    spine_roll_deg: [-30, 0, 30]
    spine_yaw_deg: [-60, -30, 0, 30, 60]
    directions: 64
    upper_seeds: 8
    refine_deg: 12
    refine_rounds: 2
    passes: 2
    candidates: 3
    # a cold start ending above this energy (without the reverse term) is fitted once more from its own
    # trunk with the limbs searched again and from its limb pass (each limb searched on the others, on
    # the fit and its runner-up trunks), the lower energy kept (README, "cold starts in any pose").
    # 0.9 -> 0.8: clothed random 9 (first fit 0.845, left hand and right hip off) and squat 2 (second look
    # ending at 0.855, then the limb pass 0.505) now take the looks they need: whole clothed library 97.1 ->
    # 98.0%, 2.91 -> 2.90 mm, naked unchanged (README, "The second look's threshold")
    second_look_energy: 0.8
    # a limb-pass fit is kept only when its energy is 5% lower: a runner-up trunk's fit can end at about
    # the same energy in a wrong pose (a naked random pose: 2.80 against 2.83, 16 mm against 4.5)
    second_look_margin: 0.05
    limbs:
      arm:
        joints: [left_shoulder, left_elbow, left_wrist]
        bend: [0, 0, 1]
        bend_deg: [0, 30, 60, 90, 120, 150]
        bend_range_deg: [0, 150]
        twist_deg: [-120, -60, 0, 60, 120, 180]
        # across the body at most 30 degrees past the midline, behind the body at most about 50 degrees
        limits: [[-1, 0, 0, 0.5], [0, 0, -1, 0.75]]
      leg:
        joints: [left_hip, left_knee, left_ankle]
        bend: [0, 0, -1]
        bend_deg: [0, 30, 60, 90, 120, 150]
        bend_range_deg: [0, 150]
        twist_deg: [-30, 0, 30]
        # inwards at most about 27 degrees, outwards about 50, backwards about 37, up to 37 above horizontal
        limits: [[-1, 0, 0, 0.45], [1, 0, 0, 0.75], [0, 0, -1, 0.6], [0, 1, 0, 0.6]]
# A standing person's points lie within 2-3 median radii of the median point, a floor around the
# feet within 3-4; support planes: 1 cm slab, at least 1% of the points, the rest at least 25 cm above.
cleaning:
  far_outlier_factor: 8
  duplicate_tolerance_m: 1.0e-6
  max_points: 200000
  floor_tolerance_m: 0.01
  floor_min_fraction: 0.01
  floor_min_height_m: 0.25
  floor_max_tilt_deg: 45
  floor_max_planes: 3
  min_component_fraction: 0.002
  seed: 0
# fusion from the mean shape as well: the registrations' betas (fitted to the clothed scans as if naked) start
# it at loose cloth, where E_fit may hold it (out-of-model t-shirt and long pants: torso 6.4 -> 5.8 mm); the mean
# shape alone can end in a worse minimum when the person is far from it, so the fit of lower energy is kept.
# detail: E_detail in the fusion mesh (toolkit.fit.detail; refine.detail's 0.75 -> 0.4 with it): the fusion mesh
# takes the cloth's shape at scales under 5 cm (10 cm on the torso) where the shape space cannot express the
# person, the legs and torso of an out-of-model subject under the shirt and trousers (fusion 3.09 -> 2.24 mm,
# legs 4.99 -> 3.28, torso 6.72 -> 4.11); detailed out of model 2.25 -> 2.17 and 1.85 -> 1.83 mm, in model 1.61
# -> 1.61 and 1.37 -> 1.33 (README, "E_detail per body part"). 0.4-0.6 about the same; 0.25 and 0.75 with the
# refinement's 0.75 lost in model (1.65, 1.66 mm)
# start_margin: the fit from the mean shape is kept unless the registrations' start ends more than 10% lower.
# Since the fusion mesh has E_detail the registrations' start ends 1-5% lower with the torso at loose cloth (an
# out-of-model subject's t-shirt: fusion torso 6.41 mm against 3.80 from the mean; the lowest energy: margin 0):
# detailed out of model 2.24 -> 2.09 (`benchmark --quick`'s subject) and 2.16 -> 2.15 mm (the protocol's), the
# soccer outfit and naked the same, in model 1.61 -> 1.62 and 1.33 -> 1.33 (README, "The fusion mesh from the
# mean shape"); when the mean start fails (tests/test_pipeline.py's coarse test model: energy 15.8 against 0.80,
# fusion 28 mm against 5) the registrations' is kept. The all-cloth ablation keeps the lowest energy (from the
# mean alone out of model 2.92 -> 3.00 and 2.75 -> 2.88 mm).
fusion: {sample_period_s: 0.3333333333333333, start_shapes: [mean, registrations], start_margin: 0.1, detail: 0.5}
segmentation:
  fit_points: 20000
  max_modes: 8
  bic_margin: 0.01
  skin_lift: 0.5
  garment_share: 0.2
  shared_share: 0.15
  point_cost_cap: 10.0
  seed: 0
  pairwise: 1.0
  prefer: 2.0
  forbid: 1000.0
  refine_k: 4
  refine_margin: 1.0
initialisation: {landmarks: false}
eval:
  metric: gt_to_estimate
  subject_order: ["00005", "00096", "00032", "00057", "03223", "00114"]
  bidirectional: true
  units_out: mm
  heatmap_max_mm: 10
  paper:
    detailed: {tilt_twist_left: 2.40, hips: 2.55, shoulders_mill: 2.55}
    all_cloth: {tilt_twist_left: 2.90, hips: 3.05, shoulders_mill: 3.01}
