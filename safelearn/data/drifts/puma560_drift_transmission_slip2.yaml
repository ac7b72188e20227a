# puma560_drift_transmission after an encoder slip of +0.3 deg on joint 2 (a jump during
# work: `safelearn operate --change`). Only joint_offsets_deg differs (0.38 -> 0.68).
description: the transmission drift after a 0.3 deg encoder slip on joint 2
joint_offsets_deg: [-0.55, 0.68, -0.47, 0.61, -0.36, 0.52]
transmission:
  amplitude_deg: [0.11, 0.08, 0.12, 0.09, 0.10, 0.13]
  phase_deg:     [30, -75, 140, 10, -160, 85]
dh_delta:
  a_mm:      [-1.2, 1.9, -1.4, 0, 0, -0.7]
  d_mm:      [2.1, -1.5, -1.1, 2.3, 0, -0.9]
  alpha_deg: [-0.28, 0.22, -0.35, 0.3, -0.19, 0.15]
tool_mm: [-1.0, 2.5, 118.5]
