# A purely geometric drift of the PUMA 560 (encoder offsets, DH deltas) with the bare
# flange as the tool point: what launch loads do. No transmission error.
description: PUMA 560 after launch, geometric drift, bare flange (no tool change)
joint_offsets_deg: [0.42, -0.61, 0.35, -0.52, 0.47, 0.66]
dh_delta:
  a_mm:      [1.3, -2.2, 1.1, 0, 0, 0.8]
  d_mm:      [-1.6, 2.4, 0.9, -1.8, 0, 1.2]
  alpha_deg: [0.25, -0.31, 0.18, -0.27, 0.33, 0.2]
  theta_deg: [0, 0, 0, 0, 0, 0]
