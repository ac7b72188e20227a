# The shipped PUMA 560 (safelearn/data/robots/puma560.yaml) with its encoders declared:
# one count is 0.002 deg at every joint (a 17-bit absolute encoder on the joint side reads
# 0.0027 deg). Its name stays puma560 so that the shipped scenes' home poses apply; a run
# made with this file records it (model.json robot.file) and every command uses it.
# `safelearn relearn --robot examples/robots/puma560_encoders.yaml --scene station_rack ...`
# PUMA 560 in the standard Denavit–Hartenberg convention of Fu, Gonzalez & Lee
# (the paper's reference [1]): A_i = Rz(q_i + theta_offset_i)·Tz(d_i)·Tx(a_i)·Rx(alpha_i).
# Frame 0 sits on the axis of joint 1 at the height of the shoulder (joint 2 axis).
# The end-effector frame is DH frame 6 moved by tool_mm (the bare flange here).
# The URDF beside this file is generated from it: `safelearn urdf --all`.
name: puma560
description: Unimation PUMA 560, six revolute joints, spherical wrist
convention: standard_dh
dh:
  a_mm:      [0, 431.8, -20.32, 0, 0, 0]
  d_mm:      [0, 149.09, 0, 433.07, 0, 56.25]
  alpha_deg: [-90, 0, 90, -90, 90, 0]
  theta_offset_deg: [0, 0, 0, 0, 0, 0]
tool_mm: [0, 0, 0]
limits_deg:              # hardware limits
  lower: [-160, -225, -45, -110, -100, -266]
  upper: [160, 45, 225, 170, 100, 266]
workspace_deg:           # the paper's learning workspace (section 4)
  lower: [-150, -215, -35, -110, -100, -100]
  upper: [-10, -100, 80, 170, 100, 100]
home_deg: [-80, -160, 20, 30, 40, 0]
# Collision primitives, each attached to a DH frame (0 = base, i = link i), sizes
# and placements in mm/deg in that frame; capsules and cylinders lie along local z.
collision:
  - {name: pedestal, link: 0, shape: cylinder, radius_mm: 80, length_mm: 470, xyz_mm: [0, 0, -435]}
  - {name: shoulder, link: 1, shape: capsule, radius_mm: 100, length_mm: 150, rpy_deg: [-90, 0, 0]}
  - {name: upper_arm, link: 2, shape: capsule, radius_mm: 75, length_mm: 431.8,
     xyz_mm: [-215.9, 0, 0], rpy_deg: [0, 90, 0]}
  - {name: forearm, link: 3, shape: capsule, radius_mm: 50, length_mm: 240, xyz_mm: [0, 0, 150]}
  - {name: wrist, link: 4, shape: sphere, radius_mm: 45}
  - {name: wrist_flange, link: 5, shape: cylinder, radius_mm: 30, length_mm: 50, xyz_mm: [0, 0, 25]}
  - {name: flange, link: 6, shape: cylinder, radius_mm: 40, length_mm: 12, xyz_mm: [0, 0, -6]}
# link pairs that touch by construction (adjacent links are always ignored)
self_collision_ignore: [[3, 5], [4, 6]]
encoder_resolution_deg: 0.002  # one count per joint (a number, or 6)
