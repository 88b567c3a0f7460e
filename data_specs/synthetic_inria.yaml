# INRIA-like data from `undercloth synth`: INRIA's protocol and weights, exact ground truth and markers.
extends: inria
name: synthetic INRIA
description: generated untextured scan sequences in wide and layered clothing with markers and exact ground truth
synthetic: true
subjects: {}
