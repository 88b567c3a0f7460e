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
refine: {skin_factor: 10}
fusion: {sample_period_s: 0.3333333333333333}
initialisation: {landmarks: false}
eval:
  metric: gt_to_estimate
  bidirectional: true
  units_out: mm
  paper:
    detailed: {tilt_twist_left: 2.40, hips: 2.55, shoulders_mill: 2.55}
    all_cloth: {tilt_twist_left: 2.90, hips: 3.05, shoulders_mill: 3.01}
