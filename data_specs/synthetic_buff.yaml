# BUFF-like data from `undercloth synth`: BUFF's protocol and weights, exact ground truth.
# Subjects and genders come from the generated dataset.json.
extends: buff
name: synthetic BUFF
description: generated clothed scan sequences (BUFF outfits and motions) with exact ground truth
synthetic: true
subjects: {}
