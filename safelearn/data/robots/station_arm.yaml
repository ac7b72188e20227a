# A six-joint industrial arm with a spherical wrist and shoulder (a1) and elbow (a3)
# offsets, in standard DH: A_i = Rz(q_i + theta_offset_i)·Tz(d_i)·Tx(a_i)·Rx(alpha_i).
# Frame 0 is on the floor at the axis of joint 1. The URDF beside this file is
# generated from it: `safelearn urdf --all`.
name: station_arm
description: generic 6R station manipulator with offsets a1 and a3 and a spherical wrist
convention: standard_dh
dh:
  a_mm:      [150, 600, 120, 0, 0, 0]
  d_mm:      [450, 0, 0, 640, 0, 100]
  alpha_deg: [-90, 0, -90, 90, -90, 0]
  theta_offset_deg: [0, -90, 0, 0, 0, 0]
tool_mm: [0, 0, 0]
limits_deg:
  lower: [-170, -100, -180, -200, -120, -300]
  upper: [170, 150, 75, 200, 120, 300]
workspace_deg:
  lower: [-60, -10, -50, -90, -100, -100]
  upper: [60, 70, 20, 90, 100, 100]
home_deg: [0, 0, -30, 0, 60, 0]
collision:
  - {name: base, link: 0, shape: cylinder, radius_mm: 200, length_mm: 200, xyz_mm: [0, 0, 100]}
  - {name: turret, link: 1, shape: box, size_mm: [300, 250, 300], xyz_mm: [-100, 120, 0]}
  - {name: upper_arm, link: 2, shape: capsule, radius_mm: 90, length_mm: 600,
     xyz_mm: [-300, 0, 0], rpy_deg: [0, 90, 0]}
  - {name: forearm, link: 3, shape: capsule, radius_mm: 70, length_mm: 430, xyz_mm: [0, 0, 265]}
  - {name: wrist, link: 4, shape: sphere, radius_mm: 60}
  - {name: wrist_flange, link: 5, shape: cylinder, radius_mm: 40, length_mm: 90, xyz_mm: [0, 0, 45]}
  - {name: flange, link: 6, shape: cylinder, radius_mm: 50, length_mm: 15, xyz_mm: [0, 0, -7.5]}
self_collision_ignore: [[3, 5], [4, 6]]
