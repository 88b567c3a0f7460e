# What a data spec (data_specs/<kind>.yaml) may contain; toolkit/specs.py checks every spec against it.
#
# A rule has a `type`: str, number (int or float), int, bool, list (of `items`), dict (fixed `keys`,
# anything else is an error) or map (free keys, each value checked against `values`).
# Options: `required: true`, `nullable: true` (null allowed), `enum: [...]`, `min:` (numbers),
# `key_type: int` (maps whose keys are integers; keys are strings otherwise), `doc:` (what it means),
# `default: <value>` (the value of an absent key) or `default_from: <key>` (absent: the value of that
# sibling key). toolkit/specs.py fills the defaults in, so a loaded spec has every key that has one.
# `extends: <kind>` inherits another spec: dict values merge key by key, every other value (maps
# included) is replaced as a whole. Required keys are checked after `extends:` is resolved.
# Adding a key: add it to the spec files that use it and a rule for it here.
type: dict
keys:
  extends: {type: str, doc: name of the spec this one inherits from (see above)}
  name: {type: str, required: true, doc: display name of the dataset}
  description: {type: str}
  layout: {type: str, enum: [buff], required: true, doc: folder layout (docs/data-layout.md)}
  units: {type: str, enum: [mm, m], required: true, doc: coordinate units of scans and ground truth when dataset.json does not say}
  fps: {type: number, min: 0, required: true, doc: frames per second; a frame's time is its number / fps}
  colour: {type: bool, required: true, doc: scans carry per-vertex colour}
  synthetic: {type: bool, doc: written by the project's generator (exact ground truth)}
  subjects:
    type: map
    required: true
    doc: subject id -> facts about the subject
    values:
      type: dict
      keys:
        gender: {type: str, enum: [female, male], nullable: true, doc: null when not known}
        note: {type: str}
  garments:
    type: map
    required: true
    doc: garment code (text before the first underscore of a sequence folder) -> description
    values: {type: str}
  actions: {type: list, items: {type: str}, required: true, doc: motion names in table order}
  labels:
    type: map
    doc: label value in labels.<NNNNNN>.npy -> meaning
    key_type: int
    values: {type: str}
  weights:
    type: dict
    required: true
    doc: single-frame objective weights (lambda), terms normalised by their residual counts
    keys:
      skin: {type: number, min: 0, required: true}
      outside: {type: number, min: 0, required: true}
      fit: {type: number, min: 0, required: true}
      cpl: {type: number, min: 0, required: true}
      prior: {type: number, min: 0, required: true}
      joints: {type: number, min: 0, default: 0, doc: weight of the given-landmark term (init_joints.npz joints against the body's regressed joints) in every fit of a frame; 0 or absent = landmarks initialise the pose only}
  all_cloth_weights:
    type: dict
    default: {}
    doc: weights that replace those above in the fusion and refinement stages of the all-cloth ablation (`undercloth fit --all-cloth`)
    keys:
      skin: {type: number, min: 0}
      outside: {type: number, min: 0}
      fit: {type: number, min: 0}
      cpl: {type: number, min: 0}
      prior: {type: number, min: 0}
      detail: {type: number, min: 0, doc: "E_detail's weight (toolkit.fit.detail) in the ablation's fusion mesh and refinement (instead of refine.detail and fusion.detail there, unless all_cloth_refine_weights gives the refinement its own)"}
  all_cloth_refine_weights:
    type: dict
    default: {}
    doc: weights that replace those of all_cloth_weights in the refinement stage of the all-cloth ablation
    keys:
      outside: {type: number, min: 0}
      fit: {type: number, min: 0}
      cpl: {type: number, min: 0}
      detail: {type: number, min: 0, doc: "E_detail's weight in the ablation's refinement"}
  all_cloth_solver:
    type: dict
    default: {}
    doc: solver settings that replace those of `solver:` in the fusion and refinement stages of the all-cloth ablation
    keys:
      fit_sigma_m: {type: number, min: 0, nullable: true, doc: "E_fit's Geman-McClure scale (solver.fit_sigma_m) there"}
      fit_sigma_part_m: {type: map, values: {type: number, min: 0}, doc: "E_fit's scale per body part (solver.fit_sigma_part_m) there"}
      cpl_part_factor: {type: map, values: {type: number, min: 0}, doc: "E_cpl's multiplier per body part (solver.cpl_part_factor) there"}
      refine_cpl_template: {type: bool, doc: "the refinement's E_cpl against the fusion mesh (solver.refine_cpl_template) there"}
      detail_tight_m: {type: number, min: 0, nullable: true, doc: "E_detail's band by tight cloth (solver.detail_tight_m) there"}
  refine:
    type: dict
    required: true
    doc: per-frame detail refinement
    keys:
      skin_factor: {type: number, min: 0, required: true, doc: l_skin multiplier}
      detail: {type: number, min: 0, default: 0, doc: "l_detail, the weight of E_detail (toolkit.fit.detail) in the refinement (fusion.detail in the fusion mesh): body vertices under cloth pulled along their normals by the short-scale part of their gap to the cloth (the gap less its smooth part over solver.detail_smooth_m), so the body takes the cloth's shape at short scales; 0 = off"}
      free_pose: {type: bool, default: false, doc: the refinement also moves pose and translation from the registration's (untextured scans, whose registration had no skin to align to)}
  solver:
    type: dict
    required: true
    doc: single-frame fit settings (toolkit.fit.frame), lengths in metres
    keys:
      length_unit_m: {type: number, min: 0, required: true, doc: length unit of the data and coupling residuals (balances them against the priors)}
      sigma_m: {type: list, items: {type: number}, required: true, doc: Geman-McClure scale of E_skin, annealed over the first globals iterations}
      tau_m: {type: number, min: 0, required: true, doc: E_fit weight exp(-geodesic distance to skin / tau)}
      fit_weight_floor: {type: map, values: {type: number, min: 0}, default: {}, doc: "per semantic body part, the smallest E_fit weight of its vertices however far from skin (E_fit's weight is max(exp(-d_geo / tau), this); 0 elsewhere): cloth tight on the body far from any skin (socks) then holds it, fit_sigma_m keeping loose cloth from pulling much"}
      fit_sigma_m: {type: number, min: 0, nullable: true, default: null, doc: Geman-McClure scale of E_fit (cloth farther from the body pulls little); null = squared distance}
      fit_sigma_part_m: {type: map, values: {type: number, min: 0}, default: {}, doc: "per semantic body part, E_fit's Geman-McClure scale of its vertices (the larger of it and fit_sigma_m; fit_sigma_m elsewhere, and no effect when that is null): cloth over those parts pulls from farther"}
      skin_reverse: {type: number, min: 0, required: true, doc: weight (x l_skin) of body-to-skin-scan distances in the globals stage only (convergence aid)}
      normal_min_dot: {type: number, required: true, doc: skin correspondences whose scan and body normals have a smaller dot product count as outliers}
      cloth_normal_min_dot: {type: number, nullable: true, default: null, doc: "body vertices whose normal and their nearest cloth point's have a smaller dot product get no E_outside or E_fit (the inside of a skirt faces the legs: it is not cloth over them); null = no such test"}
      max_vertex_dist_m: {type: number, min: 0, required: true, doc: body vertices farther than this from the scan get no cloth term}
      detail_smooth_m: {type: number, min: 0, default: 0.05, doc: "E_detail: the scale over which the gap between body and cloth may change freely; the cloth's shape at shorter scales goes onto the body"}
      detail_smooth_part_m: {type: map, values: {type: number, min: 0}, default: {}, doc: "per semantic body part, E_detail's smoothing scale on its vertices (the larger of it and detail_smooth_m; an edge takes the larger of its two vertices'): the cloth's shape at longer scales goes onto those parts"}
      detail_skin_m: {type: number, min: 0, default: 0, doc: "E_detail acts on body vertices under cloth at least this far from skin (geodesically on the body): nearer, at a collar, cuff or waistband, the gap to the cloth changes fast and E_fit holds the body"}
      detail_neighbours: {type: int, min: 2, default: 16, doc: "E_detail: a vertex's gap to the cloth is the median over this many nearest scan points of their distance along its normal"}
      detail_tight_m: {type: number, min: 0, nullable: true, default: null, doc: "E_detail on a scan without skin (the all-cloth ablation): vertices whose smooth gap to the scan is under this stand for skin (bare skin, tight cuffs and collars), and E_detail leaves out those within detail_skin_m of them too; null = no such band"}
      max_skin_points: {type: int, min: 1, required: true, doc: skin scan points used by E_skin (random subset)}
      proxy_vertices: {type: int, min: 1, required: true, doc: model vertices used by the globals stage (joint regressor support included)}
      globals_skin_points: {type: int, min: 1, required: true, doc: skin points used by the globals stage}
      flip_skin_points: {type: int, min: 1, required: true, doc: skin points used to test the front/back flip}
      cpl_vertex: {type: number, min: 0, required: true, doc: weight of the vertex part of E_cpl relative to its edge part}
      cpl_part_factor: {type: map, values: {type: number, min: 0}, required: true, doc: E_cpl multiplier per semantic body part}
      refine_cpl_template: {type: bool, default: false, doc: "the refinement's E_cpl couples T_Est to the template it starts from (the fusion mesh T_Fu) instead of the model's shape M(beta, 0), so the per-frame fit keeps the fusion's personal shape where the scan does not hold it (set in all_cloth_solver: no skin to hold it)"}
      pose_prior_sigma: {type: map, values: {type: number, min: 0}, required: true, doc: pose prior std (rad), key default or a joint name}
      pose_prior_axis_sigma: {type: map, values: {type: list, items: {type: number, min: 0}}, default: {}, doc: "per joint name, the pose prior std (rad) of each axis-angle component (x, y, z in the rest frame: x left-right, y up, z forward), e.g. a near-hinge knee [0.3, 0.05, 0.05]"}
      cold_pose_prior_scale: {type: number, min: 0, default: 1.0, doc: "the pose prior's std times this in an automatic cold start (no previous frame, no given joints) on points labelled skin and cloth"}
      joint_limit_sigma: {type: number, min: 0, default: 0.01, doc: "E_prior's penalty beyond a joint limit of solver.pose_search.limbs (bend range, upper-bone half-spaces): l_prior x (violation / this)^2, violation in rad (direction cosines for the half-spaces)"}
      iterations_flip: {type: int, min: 0, required: true, doc: first-depth-stage iterations per front/back candidate}
      iterations_joints: {type: int, min: 0, required: true, doc: Gauss-Newton iterations of the joint (landmark) initialisation}
      pose_depth_stages: {type: list, items: {type: int}, required: true, doc: globals sub-stages freeing joints up to this tree depth (SMPL - 3 ankles and spine3, 5 shoulders and head, 8 all)}
      iterations_globals: {type: int, min: 0, required: true, doc: pose, translation and shape iterations per depth stage}
      iterations_free: {type: int, min: 0, required: true, doc: joint iterations of globals and the free-form template}
      iterations_free_warm: {type: int, min: 0, default_from: iterations_free, doc: the same for a fit warm-started from the previous frame with the pose free (the registration of a sequence)}
      free_form_pose: {type: bool, default: true, doc: the free-form stage also moves pose and translation; false keeps the globals stage's pose and moves T_Est and beta only (much cheaper)}
      warm_free_form_pose: {type: bool, default: true, doc: the same for a warm-started fit (init given); false holds the pose the globals stage found from the previous frame}
      damping: {type: number, min: 0, required: true, doc: initial Levenberg-Marquardt damping on diag of the globals block}
      max_rotation_step: {type: number, min: 0, required: true, doc: largest joint rotation change (rad) of one step; longer steps are scaled down}
      tolerance: {type: number, min: 0, required: true, doc: stop a stage when the energy falls by less than this fraction}
      blas_threads: {type: int, min: 1, required: true, doc: BLAS threads during a fit (small matrices; frames run in parallel processes)}
      pose_search:
        type: dict
        required: true
        doc: cold-start pose search (toolkit.fit.pose_search), used when no previous fit and no given joints initialise a frame
        keys:
          points: {type: int, min: 10, required: true, doc: body surface points scored (about; every k-th model vertex)}
          scan_points: {type: int, min: 10, required: true, doc: random scan points whose coverage by the body parts is scored}
          grid_cell_m: {type: number, min: 0, required: true, doc: cell of the voxel grid of distances to the scan that scores body points}
          hidden_m: {type: list, items: {type: number}, required: true, doc: "body points between these depths (near, far; metres) behind skin, by the scan's normals, cost nothing: hidden by contact (a palm on the hip)"}
          sigma_m: {type: number, min: 0, required: true, doc: scale of the robust distance cost d^2 / (d^2 + sigma^2)}
          sigma_coarse_m: {type: number, min: 0, required: true, doc: the same scale for the coarse grids (wider, as their candidates are far from exact fits)}
          coverage_weight: {type: number, min: 0, required: true, doc: weight of the scan-coverage term against the body-on-scan term}
          explained_m: {type: number, min: 0, required: true, doc: scan points this close to the parts a stage holds fixed are not re-scored}
          coverage_share: {type: number, min: 0, required: true, doc: share of a stage's hypotheses (best body-on-scan term first) also scored for coverage}
          yaw_steps: {type: int, min: 1, required: true, doc: facing directions tried for the root}
          pitch_deg: {type: list, items: {type: number}, required: true, doc: forward tilts of the root tried}
          drop_m: {type: list, items: {type: number}, required: true, doc: pelvis heights tried, below that of the upright body standing on the scan's floor}
          back_m: {type: list, items: {type: number}, required: true, doc: "pelvis starts tried this many metres behind the scan's median point, along the facing (a person bending forward or squatting has the pelvis behind it)"}
          icp_steps: {type: int, min: 0, required: true, doc: rigid translation steps of every root hypothesis onto the scan}
          icp_reach_m: {type: number, min: 0, required: true, doc: half the largest correspondence distance of those steps}
          roots: {type: int, min: 1, required: true, doc: distinct root hypotheses searched further}
          root_refits: {type: int, min: 1, required: true, doc: "root hypotheses (best by the trunk's energy) fitted again on their whole trunk, bent as it fits best, before the distinct `roots` are kept"}
          spine_pitch_deg: {type: list, items: {type: number}, required: true, doc: forward bends of spine1-3 tried (in all)}
          spine_roll_deg: {type: list, items: {type: number}, required: true, doc: sideways bends of spine1-3 tried}
          spine_yaw_deg: {type: list, items: {type: number}, required: true, doc: twists of spine1-3 tried}
          directions: {type: int, min: 4, required: true, doc: upper-bone directions on the sphere (before the joint limits)}
          upper_seeds: {type: int, min: 1, required: true, doc: best upper-bone directions (scored alone) whose bend and twist grid is searched}
          refine_deg: {type: number, min: 0, required: true, doc: first step of the local refinement of a limb (halved every round)}
          refine_rounds: {type: int, min: 0, required: true, doc: local refinement rounds of a limb}
          passes: {type: int, min: 1, required: true, doc: passes over the spine and limbs (later passes refine locally)}
          candidates: {type: int, min: 1, required: true, doc: best hypotheses handed to the LM fit, which keeps the lowest energy}
          second_look_energy: {type: number, min: 0, default: .inf, doc: "a cold start whose fit ends above this energy (without the reverse term) is fitted again from the second look's starts in turn while its energy stays above this: its own trunk with the limbs searched again, then itself and its best runner-up trunk with each limb searched again on the others (toolkit.fit.init.second_look); a lower energy is kept"}
          second_look_margin: {type: number, min: 0, default: 0.0, doc: "a second-look fit after the first (the limb passes) replaces the fit only when its energy is lower by this share"}
          limbs:
            type: map
            required: true
            doc: two-bone limbs searched, given for the left side (the right mirrored)
            values:
              type: dict
              keys:
                joints: {type: list, items: {type: str}, required: true, doc: root, middle and end joint}
                bend: {type: list, items: {type: number}, required: true, doc: direction the end moves when the middle joint bends (rest pose axes)}
                bend_deg: {type: list, items: {type: number}, required: true, doc: middle-joint bends of the coarse grid (0 = straight)}
                bend_range_deg: {type: list, items: {type: number}, required: true, doc: "joint limits of the bend (min, max); never negative: no elbow or knee bends backwards"}
                twist_deg: {type: list, items: {type: number}, required: true, doc: turns of the hinge about the upper bone in the coarse grid}
                limits: {type: list, items: {type: list, items: {type: number}}, required: true, doc: "joint limits of the upper bone direction u: half-spaces (ax, ay, az, c) meaning u . a <= c"}
  cleaning:
    type: dict
    required: true
    doc: scan cleaning before any geometry (toolkit.scan.clean_scan), lengths in metres
    keys:
      far_outlier_factor: {type: number, min: 0, required: true, doc: points farther from the scan's median point than this many median radii are far outliers}
      duplicate_tolerance_m: {type: number, min: 0, required: true, doc: vertices closer than this are merged}
      max_points: {type: int, min: 1, required: true, doc: larger scans are drawn down to this many points (uniform random subset)}
      floor_tolerance_m: {type: number, min: 0, required: true, doc: half thickness of a support plane (floor, turntable top); points on it or beyond it are removed}
      floor_min_fraction: {type: number, min: 0, required: true, doc: a support plane holds at least this fraction of the points}
      floor_min_height_m: {type: number, min: 0, required: true, doc: the points off a support plane lie at least this high above it (median); flat body parts do not}
      floor_max_tilt_deg: {type: number, min: 0, default: 45, doc: "a support plane's normal towards the person is at most this far from +Y (up): a support is under the person, not on its back"}
      floor_max_planes: {type: int, min: 0, required: true, doc: at most this many support planes are removed (0 = keep floors)}
      min_component_fraction: {type: number, min: 0, required: true, doc: floating components with fewer than this fraction of the points are debris}
      seed: {type: int, required: true, doc: random seed of the point sampling and the plane search}
  fusion:
    type: dict
    required: true
    keys:
      sample_period_s: {type: number, min: 0, required: true, doc: one frame every this many seconds goes into the fusion scan}
      detail: {type: number, min: 0, default: 0, doc: "E_detail's weight (toolkit.fit.detail) in the method's fusion mesh (the all-cloth ablation's is all_cloth_weights.detail); 0 = none"}
      start_shapes: {type: list, items: {type: str, enum: [mean, registrations]}, default: [registrations], doc: "the fusion mesh is fitted from each of these betas and the fit of lowest energy kept: mean, the model's mean shape; registrations, the mean of the registrations' betas (fitted to the clothed scans as if naked, so too fat by the clothing: E_fit's robust cost may then hold the body at loose cloth)"}
      start_margin: {type: number, min: 0, max: 1, default: 0, doc: "the method's fusion mesh keeps the fit from the first of start_shapes unless another ends at an energy lower by more than this fraction of its (0: the lowest energy; the all-cloth ablation always keeps the lowest)"}
  segmentation:
    type: dict
    required: true
    doc: skin/garment segmentation (toolkit.segment); costs in nats, per template vertex
    keys:
      fit_points: {type: int, min: 1, required: true, doc: first-frame colours (random subset) the mixture is fitted on}
      max_modes: {type: int, min: 1, required: true, doc: BIC is computed for k = 1..max_modes}
      bic_margin: {type: number, min: 0, required: true, doc: smallest k with BIC within this fraction of the BIC(1)-to-best drop}
      skin_lift: {type: number, min: 0, required: true, doc: a mode is skin when its head-and-hands share is this many times the overall share (a colour that appears on the bare parts at this rate is not a garment's)}
      garment_share: {type: number, min: 0, required: true, doc: a garment mode with less than this share on torso+upper arms and on thighs is a further garment}
      shared_share: {type: number, min: 0, required: true, doc: a skin mode filling this fraction of the torso (or an upper mode of head+hands) counts in both classes}
      skin_like_distance: {type: number, min: 0, default: 1.5, doc: "Mahalanobis distance of the torso's skin-coloured points from the head-and-hands skin (bare covariance) at which the torso is taken to wear a skin-coloured garment (skin modes then count as upper garment there)"}
      point_cost_cap: {type: number, min: 0, required: true, doc: cap of one point's -log P(label | colour)}
      seed: {type: int, required: true, doc: random seed of the subsample and the mixture fit}
      pairwise: {type: number, min: 0, required: true, doc: Potts weight per template mesh edge}
      prefer: {type: number, min: 0, required: true, doc: prior cost of not taking a part's preferred label (head, hands skin; torso upper; thighs lower)}
      forbid: {type: number, min: 0, required: true, doc: prior cost of a forbidden label (upper body lower garment; calves, feet upper garment)}
      refine_k: {type: int, min: 1, required: true, doc: a scan point chooses among the labels of its k nearest template vertices (1 = nearest vertex only)}
      refine_margin: {type: number, min: 0, required: true, doc: nats by which a point's colour must favour another nearby label to take it}
      geometric:
        type: dict
        default: {}
        doc: skin without colour (toolkit.segment.geometric), for scans with no colour
        keys:
          hug_m: {type: number, min: 0, default: 0.009, doc: gap (scan point to registered body) at which P(skin) is 0.5}
          hug_scale_m: {type: number, min: 0, default: 0.002, doc: width of the logistic P(skin) in the gap}
          gap_max_m: {type: number, min: 0, default: 0.015, doc: a scan point farther than this from the registered body is never skin}
          slide_m: {type: number, min: 0, default: 0.006, doc: skin cost (std over frames of a vertex's gap / slide_m)^2}
          sequence_weight: {type: number, min: 0, default: 1.0, doc: weight of the sequence's mean P(skin) per vertex against the frame's own}
          skin_bias: {type: number, min: 0, default: 1.0, doc: nats on the skin label, so only sure skin is skin}
          frames: {type: int, min: 1, default: 10, doc: registered frames (spread over the sequence) that measure hug and slide}
  tracking:
    type: dict
    default: {}
    doc: registration of a sequence (toolkit.tracking) and the fit quality of its frames (toolkit.fit.quality)
    keys:
      bridge_step: {type: int, min: 0, default: 3, doc: "chunk key frames are registered one after another, each warm-started from the previous key through every bridge_step-th frame of the sequence between them (fitted coarsely, not kept); 0 = straight from the previous key"}
      quality_points: {type: int, min: 1, default: 20000, doc: scan points (evenly strided) the quality measures use}
      skin_far_m: {type: number, min: 0, default: 0.01, doc: a skin scan point farther than this from the fitted surface is unexplained}
      cloth_far_m: {type: number, min: 0, default: 0.08, doc: the same for cloth scan points (which may stand off the body); a fitted vertex this far from every scan point is uncovered}
      window: {type: int, min: 1, default: 5, doc: a frame is compared with the median of the frames this many either side}
      ratio: {type: number, min: 1, default: 2.0, doc: "a frame is bad when its score (unexplained + uncovered shares) exceeds ratio x the smaller of its neighbours' median and the sequence median ..."}
      floor: {type: number, min: 0, default: 0.02, doc: "... and this absolute score"}
      refit_rounds: {type: int, min: 0, default: 3, doc: "rounds of re-fitting the runs of bad frames from their neighbours (a frame is tried once; a mended stretch lowers the sequence median, so another round may find more)"}
  initialisation:
    type: dict
    default: {}
    doc: pose initialisation protocol
    keys:
      landmarks: {type: bool, default: false, doc: initialise the pose from init_joints.npz (given landmarks)}
      smooth_s: {type: number, min: 0, default: 0, doc: the given landmarks are averaged over frames with Gaussian weights of this scale in seconds (0 = as given)}
  eval:
    type: dict
    doc: evaluation protocol
    keys:
      metric: {type: str, enum: [gt_to_estimate, landmark_to_body], required: true}
      bidirectional: {type: bool, doc: also report the estimate-to-GT and symmetric mean}
      units_out: {type: str, enum: [mm, m], doc: units of reported errors}
      correspondence_sets: {type: int, min: 1, doc: marker-to-vertex correspondences computed in this many frames}
      subject_order: {type: list, items: {type: str}, doc: subject columns of the results table in this order (others follow sorted)}
      landmark_thresholds_mm: {type: list, items: {type: number}, doc: x axis of the landmark accuracy curve}
      heatmap_max_mm: {type: number, min: 0, doc: top of the heat maps' and 3D viewer's colour scale (mm), the same in every report; larger distances show in the overflow colour (without it the 95th percentile of the errors shown)}
      paper:
        type: map
        doc: published averages per method (mm) for comparison, method -> action -> value
        values: {type: map, values: {type: number}}
