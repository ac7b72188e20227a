# The paper's own setting: the robot alone, its bare flange as the tool point (no
# gripper, no card), nothing around it; only self-collision (with the margin) is checked.
# `safelearn relearn --scene bare` reproduces what `safelearn bench paper` learns.
name: bare
description: the robot alone with its bare flange, no tool, no obstacles
base: {xyz_mm: [0, 0, 0], rpy_deg: [0, 0, 0]}
margin_mm: 10
drift_prior: {encoder_deg: 0.5, twist_deg: 0.3, length_mm: 2.0, transmission_deg: 0.15,
              tool_mm: 2.0, sigmas: 3}
tool:
  tcp_mm: [0, 0, 0]
